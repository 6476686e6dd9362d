"""The differentiable core: Gaussian scenes, cameras, spherical harmonics, the tile
rasterizer and the PLY format. Imports nothing else of fd_jax but `errors`."""
