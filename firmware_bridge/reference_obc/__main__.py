import sys

from .obc import main

sys.exit(main())
