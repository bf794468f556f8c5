"""`python -m prospect_flow ...` is the `prospect` command."""

import sys

from prospect_flow.apps.cli import main

sys.exit(main())
