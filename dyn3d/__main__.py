import sys

from dyn3d.cli import main

sys.exit(main())
