import sys

from netcatch.cli import main

sys.exit(main())
