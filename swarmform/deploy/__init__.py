"""Deployment: docker-compose generation (`compose`) and container health probes (`health`)."""
