import sys

from duss.cli import main

sys.exit(main())
