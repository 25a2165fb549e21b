"""The pipeline's stages on top of fitting: closed-loop evaluation, DAgger, release, the
experiment presets, the experiment runner and its report."""
