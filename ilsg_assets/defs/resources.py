"""Settings every asset shares: where the data root is and which profile sizes the run."""

import dagster as dg

from pipelines.paths import DataRoot
from pipelines.profiles import Profile, get_profile


class IlsgResource(dg.ConfigurableResource):
    """The data root and the profile. Unset fields fall back, at run time, to `$ILSG_HOME`
    (default `.ilsg/` in the checkout) and `$ILSG_PROFILE` (default `quick`)."""

    home: str | None = None
    profile: str | None = None

    def root(self) -> DataRoot:
        return DataRoot.resolve(self.home)

    def get_profile(self) -> Profile:
        return get_profile(self.profile)


@dg.definitions
def resources() -> dg.Definitions:
    return dg.Definitions(resources={"ilsg": IlsgResource()})


def resources_for(home: str | None = None, profile: str | None = None) -> dict:
    """Every resource the assets use, for one data root and profile (tests, scripts)."""
    from ilsg_assets.defs.io import dataset_io, json_io
    from ilsg_assets.defs.mdp.resources import MdpResource

    return {"ilsg": IlsgResource(home=home, profile=profile), "mdp": MdpResource(), "json_io": json_io,
            "dataset_io": dataset_io}
