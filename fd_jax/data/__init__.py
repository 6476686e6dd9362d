"""Inputs and files: image and depth readers (`readers`), atomic JSON / image / media
writers (`writers`), the staged workdir (`workdir`), the input view and its
preprocessing (`inputs`), the Replica-20 layout (`replica`) and the procedural synthetic
room (`synthetic`)."""
