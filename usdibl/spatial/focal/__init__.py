"""The focal volume's code, one module per step (its public face is :mod:`usdibl.spatial.focal_volume`).

``grid`` (planning) -> ``kernel`` (the native tracer) -> ``partials`` (distributed sums) ->
``sampling`` (fields and focal surfaces); ``reference`` is the numpy traversal for tests and
``files`` the OpenVDB side (file access in :mod:`usdibl.io.vdb`).
"""
