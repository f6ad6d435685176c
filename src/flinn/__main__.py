"""``python -m flinn``: the command line (also under ``torchrun ... -m flinn``)."""

import sys

from .cli import main

sys.exit(main())
