"""The viser scene (in the HTTP process): the live scene and its panels, the camera, and the
self-contained flight page."""
