"""Controllers: what decides a CAV's acceleration. Every controller sees the same observation
batch (`pipelines.features` order) and returns one acceleration per vehicle; the safety law in
`pipelines.simulation` applies it."""

from pipelines.controllers.base import ConstantController, Controller, GlosaController, IdmController

__all__ = ["Controller", "IdmController", "GlosaController", "ConstantController", "make_controller"]


def make_controller(method: str) -> Controller:
    """A controller by method name: idm, glosa, mpc, constant:A (tests), policy:REF (the registry)."""
    if method == "idm":
        return IdmController()
    if method == "glosa":
        return GlosaController()
    if method == "mpc":
        from pipelines.controllers.mpc import MpcController

        return MpcController()
    if method.startswith("constant:"):
        return ConstantController(float(method.split(":", 1)[1]))
    if method.startswith("policy:"):
        raise NotImplementedError("policy:REF needs the model registry (issue 5), which is not built yet")
    raise ValueError(f"unknown method {method!r}; known: idm, glosa, mpc, policy:REF")
