"""One router per resource: jobs, results, anatomies, paths, system (health, ready, metrics)."""
