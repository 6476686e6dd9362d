"""Inputs and files: image / depth / JSON / media I/O and staged workdirs (`io`), the
input view and its preprocessing (`inputs`) and its intrinsics from EXIF (`exif`), the
Replica-20 layout (`replica`), Nerfstudio camera trajectories (`trajectory`) and the
procedural synthetic room (`synthetic`)."""
