import sys

from hil.campaign.cli import main

sys.exit(main())
