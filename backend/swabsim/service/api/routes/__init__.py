"""One router per resource: jobs, kinds, results, anatomies, paths, system (health, ready, metrics)."""
