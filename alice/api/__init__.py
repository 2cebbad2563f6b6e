"""The control API: FastAPI routes, the token gate and limits, hot reads, the HTTP server."""
