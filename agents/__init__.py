"""Agents trained on a learned CGPDM surrogate and evaluated on the true cloth simulator.

The surrogate environment and agents arrive with a later issue; this package will use
``cloth_gym`` and ``cgpdm`` (never the other way round).
"""
