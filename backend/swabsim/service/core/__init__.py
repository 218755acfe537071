"""Service configuration, logging and security helpers (private to :mod:`swabsim.service`)."""
