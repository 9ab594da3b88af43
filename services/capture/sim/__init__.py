"""wayguide simulator: analytic scenes, a D455 + webcams ray caster, gait and IMU, traffic.

Public API (other services code against these names)::

    from services.capture.sim import Simulator, SimFrame, SCENARIOS, Intrinsics, D455_COLOR, WEBCAM
"""

from services.capture.sim.render import D455_COLOR, WEBCAM, DepthNoise, Intrinsics, Renderer

__all__ = ["Simulator", "SimFrame", "SCENARIOS", "Intrinsics", "D455_COLOR", "WEBCAM", "Renderer", "DepthNoise"]


def __getattr__(name):
    # Lazy so that world/render can be imported before (and without) the simulator modules.
    if name in ("Simulator", "SimFrame"):
        from services.capture.sim import simulator

        return getattr(simulator, name)
    if name == "SCENARIOS":
        from services.capture.sim.scenarios import SCENARIOS

        return SCENARIOS
    raise AttributeError(name)
