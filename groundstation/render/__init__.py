"""The OSMesa trajectory renderer: nc_render*.c (C, OSMesa + libpng) and its Python wrapper (render.py)."""

from .render import ARENAS, OUTCOMES, VIEWS, RenderError, build, output_paths, render

__all__ = ["ARENAS", "OUTCOMES", "VIEWS", "RenderError", "build", "output_paths", "render"]
