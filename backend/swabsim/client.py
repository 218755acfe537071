"""``from swabsim.client import Client``: the REST API client (see :mod:`swabsim.service.client`)."""

from .service.client import ApiError, Client, JobFailed

__all__ = ["ApiError", "Client", "JobFailed"]
