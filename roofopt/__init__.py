"""roofopt: scene-grounded whole-body G1 motions for pitched roofs from VR roofing demonstrations.

Stages, one module each: capture (ingest), retargeting, geometry (roofs) and
registration, refinement (scene grounding), metrics. Artifacts that cross stages
are the data classes of :mod:`roofopt.motion` and :class:`roofopt.geometry.Roof`.
"""

__version__ = "0.1.0"
