"""Controllers: what decides a CAV's acceleration. Every controller sees the same observation
batch (`pipelines.features` order) and returns one acceleration per vehicle; the safety law in
`pipelines.simulation.harness` applies it."""

from pipelines.simulation.controllers.base import ConstantController, Controller, GlosaController, IdmController

__all__ = ["Controller", "IdmController", "GlosaController", "ConstantController", "make_controller"]


def make_controller(method: str, root=None) -> Controller:
    """A controller by method name: idm, glosa, mpc, constant:A (tests), policy:REF — a registered
    version ('crr-v2'), an alias ('champion') or a checkpoint file ('model.pt'); versions and
    aliases are looked up in `root`'s registry (default: `$ILSG_HOME`)."""
    if method == "idm":
        return IdmController()
    if method == "glosa":
        return GlosaController()
    if method == "mpc":
        from pipelines.simulation.controllers.mpc import MpcController

        return MpcController()
    if method.startswith("constant:"):
        return ConstantController(float(method.split(":", 1)[1]))
    if method.startswith("policy:"):
        from pipelines.simulation.controllers.learned import PolicyController

        ref = method.split(":", 1)[1]
        if ref.endswith(".pt"):
            return PolicyController(ref)
        from models.registry import Registry
        from pipelines.paths import DataRoot

        return PolicyController(Registry(root or DataRoot.resolve()).checkpoint(ref))  # verified against its card
    raise ValueError(f"unknown method {method!r}; known: idm, glosa, mpc, policy:VERSION|ALIAS|PATH.pt")
