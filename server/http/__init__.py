"""The HTTP process: the FastAPI app and its routes, and the client of the sim process."""
