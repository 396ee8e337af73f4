"""The fusion engine (pure) and the fusion service (its Zenoh edge).

Public API: :func:`services.fusion.engine.build_engine` -> :class:`FusionEngine` with
``admit_camera`` / ``admit_radar`` / ``set_online`` / ``step(now_ns)``; the service is
``uavfuse fusion`` (:mod:`services.fusion.service`).
"""
