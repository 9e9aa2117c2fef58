"""A policy named on a command line: a heuristic (training/policies.py), a trained checkpoint (training/runs.py) or
a `netcatch export` folder (export/deployed.py, the Python twin of the C kernel). Above both training/ and export/,
so that neither imports the other to read the third kind (export/ reads training/, never the reverse).
"""

from __future__ import annotations

import typing
from pathlib import Path

from netcatch.export import deployed, exporter
from netcatch.params import Params
from netcatch.training import policies, runs


def load_policy(spec: str, role: typing.Literal["pursuer", "evader"], params: Params,
                arena_name: str) -> policies.Policy:
    """A heuristic (or the ppa teacher) by name, a trained checkpoint by path, or an export folder (float or
    int8)."""
    path = Path(spec)
    if policies.heuristic(spec, role, params, arena_name) is not None or not path.is_dir():  # a name comes first
        return runs.load_policy(spec, role, params, arena_name, what="checkpoint or export folder")
    if not exporter.is_export_dir(path):
        raise policies.PolicyLoadError(f"{role} '{spec}' is a folder without an export (model.json, nc_model.h)")
    try:
        return deployed.ExportedPolicy(path, role, params, arena_name)
    except exporter.ExportError as err:
        raise policies.PolicyLoadError(str(err)) from None
