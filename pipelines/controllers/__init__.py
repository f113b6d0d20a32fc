"""Controllers: what decides a CAV's acceleration. Every controller sees the same observation
batch (`pipelines.features` order) and returns one acceleration per vehicle; the safety law in
`pipelines.simulation` applies it."""

from pipelines.controllers.base import ConstantController, Controller, GlosaController, IdmController

__all__ = ["Controller", "IdmController", "GlosaController", "ConstantController", "make_controller"]


def make_controller(method: str) -> Controller:
    """A controller by method name: idm, glosa, mpc, constant:A (tests), policy:PATH.pt (a checkpoint)."""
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
        ref = method.split(":", 1)[1]
        if not ref.endswith(".pt"):
            raise NotImplementedError(f"policy:{ref}: model versions and aliases need the model registry "
                                      "(issue 5), which is not built yet; give a checkpoint file, policy:PATH.pt")
        from pipelines.controllers.policy import PolicyController

        return PolicyController(ref)
    raise ValueError(f"unknown method {method!r}; known: idm, glosa, mpc, policy:PATH.pt")
