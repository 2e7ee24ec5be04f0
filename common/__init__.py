"""Shared foundation of the testbed: messages, keys, bus, link impairment, clock,
geodesy, site map, scenario playback, sensing and MCAP I/O.

Nothing here imports an agent package; the agents and ``vrc`` import from here.
"""
