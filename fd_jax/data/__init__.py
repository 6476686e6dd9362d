"""Inputs and files: image and depth readers (`readers`), atomic JSON / image / media
writers (`writers`) and their background thread (`background`), the staged workdir
(`workdir`), the input view and its
preprocessing (`inputs`) and its intrinsics from EXIF (`exif`), the Replica-20 layout
(`replica`), Nerfstudio camera trajectories (`trajectory`) and the procedural synthetic
room (`synthetic`)."""
