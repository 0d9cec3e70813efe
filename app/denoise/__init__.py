"""Denoising by component with Intel Open Image Denoise (``pyoidn``): each component's image
with its own guides, then composited (``components``); the OIDN device and filters
(``oidn_filter``)."""
from .components import Denoised, denoise_components, denoise_gold
from .oidn_filter import QUALITIES, DenoiserUnavailable

__all__ = ["QUALITIES", "Denoised", "DenoiserUnavailable", "denoise_components", "denoise_gold"]
