"""Core primitives: pose geometry, camera, mesh model, renderer, virtual crops, PnP, dense flow,
image helpers, errors, registries, caches and timings.  Imports nothing above it."""
