"""Figures on bare Agg figures: curves (``curves``) and field maps of one state (``maps``)."""
