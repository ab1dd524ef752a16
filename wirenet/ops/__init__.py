"""Batched torch ops on ``(B, 1, H, W)`` images on the 0-255 scale, one op per file.

Each op is a function holding the numerics plus a thin ``nn.Module`` holding its learnable
parameters. In exact mode the forward pass equals OpenCV bit for bit on 8-bit input. Import
them from their modules (``from wirenet.ops.canny import canny``): the package does not re-export
them, since a function named like its module would hide the module.
"""
