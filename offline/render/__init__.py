"""The reference renderer: rasterization, deferred shading, training pixels, PSNR/SSIM."""
