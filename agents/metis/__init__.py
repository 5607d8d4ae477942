"""Metis: a video generation expert and an action expert sharing one masked attention.

See ``reference/METIS_MODEL.md``. The modules: :mod:`config` (presets), :mod:`layers` and
:mod:`model` (the MoT), :mod:`codec` (the causal image codec), :mod:`text` (text encoders),
:mod:`flow` (flow matching), :mod:`sampling` (inference), :mod:`policy` (numpy <-> tensors),
:mod:`checkpoint` (safetensors + JSON), :mod:`train` (the training loop) and :mod:`agent`.
"""
