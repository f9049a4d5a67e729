"""Server layer (REST API and 3D designer): owns every thread and socket."""
