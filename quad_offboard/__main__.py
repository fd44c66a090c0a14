import sys

from quad_offboard.cli import main

sys.exit(main())
