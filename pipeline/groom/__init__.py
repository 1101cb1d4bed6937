"""Groom-ready strands: scalp rooting, collision-aware growth, guides, clumps, widths and
hair colour (``attributes.GroomAttributes`` is what the writers receive)."""
