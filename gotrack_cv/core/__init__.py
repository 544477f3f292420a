"""Core primitives: pose geometry and pose metrics, camera, mesh model, renderer, virtual crops, PnP,
dense flow, image helpers, errors, registries, caches and timings.  Imports nothing above it."""
