"""``python -m swabsim_viewer --api URL --port P``."""

from .app import main

raise SystemExit(main())
