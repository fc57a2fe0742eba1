"""The particle filter and its parts: motion, measurement, resampling, the localizer."""
