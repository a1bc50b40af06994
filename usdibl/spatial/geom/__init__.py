"""The scene model's code, one module per step (its public face is :mod:`usdibl.spatial.geometry`).

``model`` (the types) <- ``features`` + ``epipolar`` -> ``sfm`` (points from the frames);
``depth_from_focus`` (points from the focal volume); ``planes`` -> ``fit`` (room, furniture)
using ``meshes``; ``openings`` (windows cut into room faces); ``user`` (meshes from a layer).
"""
