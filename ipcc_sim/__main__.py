"""``python -m ipcc_sim`` runs the command line."""

import sys

from ipcc_sim.cli import main

sys.exit(main())
