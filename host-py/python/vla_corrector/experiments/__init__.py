"""Experiments built on VLA-Corrector (simulation pipelines; extra dependencies per experiment)."""
