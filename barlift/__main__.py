import sys

from barlift.deploy.cli import main

sys.exit(main())
