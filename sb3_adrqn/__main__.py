import sys

from sb3_adrqn.cli import main

sys.exit(main())
