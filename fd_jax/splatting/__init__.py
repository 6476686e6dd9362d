"""The differentiable core: Gaussian scenes, cameras, spherical harmonics, the tile
rasterizer (its API in `rasterizer`, over `projection`, `binning` and `compositing`) and
the PLY format. Imports nothing else of fd_jax but `errors`."""
