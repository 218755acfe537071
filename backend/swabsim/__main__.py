"""python -m swabsim"""

import sys

from .cli import main

sys.exit(main())
