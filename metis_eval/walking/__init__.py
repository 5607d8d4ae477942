"""Scoring walkers (urban navigation).

Observations at eye height, CityWalker's open loop, closed-loop walks, and the paper's CityWalker
table.
"""
