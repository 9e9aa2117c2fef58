"""`python -m netcatch.groundstation.render [options] CSV OUT_PREFIX`: build nc_render and run it."""

import sys

from .render import main

sys.exit(main())
