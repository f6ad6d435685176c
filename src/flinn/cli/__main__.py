"""``python -m flinn.cli``: the command line (also under ``torchrun ... -m flinn.cli``)."""

import sys

from . import main

sys.exit(main())
