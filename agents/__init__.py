"""Drivers: the Agent protocol and registry, observation and trajectory types, baselines, Metis."""
