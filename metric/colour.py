"""Colour constants shared by the metric, the tracer and the app."""
import numpy as np

# Rec. 709 (sRGB primaries) relative luminance of linear RGB: Y = 0.2126 R + 0.7152 G + 0.0722 B.
# Read-only, since every user shares this one array.  The tracer's kernels compile these weights
# in as constants, so tracer/kernel_cache.py keys their cache on this file too.
LUMINANCE_709 = np.array([0.2126, 0.7152, 0.0722])
LUMINANCE_709.flags.writeable = False
