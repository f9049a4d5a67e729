"""``python -m trackdesigner``: the ``trackdesigner`` command."""

import sys

from trackdesigner.cli import main

sys.exit(main())
