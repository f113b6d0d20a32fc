"""The MDP configuration every MDP asset shares, so that the drops and the dataset agree."""

import dataclasses

import dagster as dg

from pipelines.drops.mdp import VARIANTS, MdpConfig


class MdpResource(dg.ConfigurableResource):
    """Which MDP variant to build (paper §5.4) and the reward weights; recorded in lineage."""

    variant: str = "full"
    w1: float = 1.0
    w2: float = 1.0
    w3: float = 1.0

    def config(self) -> MdpConfig:
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown MDP variant {self.variant!r}; known: {', '.join(VARIANTS)}")
        base = MdpConfig()
        weighted = dataclasses.replace(base, reward=dataclasses.replace(base.reward, w1=self.w1, w2=self.w2, w3=self.w3))
        return weighted.variant(self.variant)


@dg.definitions
def resources() -> dg.Definitions:
    return dg.Definitions(resources={"mdp": MdpResource()})
