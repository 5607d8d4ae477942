"""Judging: NAVSIM PDMS/EPDMS sub-metrics, aggregation, two-stage and closed-loop scoring."""
