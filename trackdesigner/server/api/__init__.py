"""The REST API (FastAPI): the app factory, routes per resource, schemas, the track store, the
simulation jobs and the live flight."""
