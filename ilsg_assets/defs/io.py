"""How values pass between assets, under the data root the `ilsg` resource names — run config
included, since both IO managers take the configured `ilsg` resource itself (a nested copy would
keep its own, unconfigured home): small values (a model version and its lineage, the champion) as
JSON files in the lake, `lake/assets/<key>.json`, readable by people and by any process whichever
executor runs; the MDP dataset as the lake's dataset (`pipelines.drops.dataset`), loaded for the
assets that take it as an input."""

import json

import dagster as dg

from pipelines.atomic import write_text_atomic
from pipelines.drops.dataset import Dataset, read_dataset, write_dataset
from pipelines.paths import DataRoot


class JsonIOManager(dg.IOManager):
    """JSON-able outputs (dicts of versions, metrics) stored under the data root."""

    def __init__(self, root: DataRoot):
        self.root = root

    def _path(self, key: dg.AssetKey):
        return self.root.lake / "assets" / ("/".join(key.path) + ".json")

    def handle_output(self, context: dg.OutputContext, obj) -> None:
        path = self._path(context.asset_key)
        write_text_atomic(path, json.dumps(obj, indent=2, sort_keys=True, default=str))
        context.add_output_metadata({"value_path": dg.MetadataValue.path(str(path))})

    def load_input(self, context: dg.InputContext):
        path = self._path(context.asset_key)
        if not path.exists():
            raise FileNotFoundError(f"{context.asset_key.to_user_string()} has no value at {path}: materialize it first")
        return json.loads(path.read_text())


class DatasetIOManager(dg.IOManager):
    """The MDP dataset: written as `lake/mdp_dataset/` (parquet, stats.json, manifest.json last),
    loaded as a `Dataset` for the assets downstream (its manifest holds the support and the zone)."""

    def __init__(self, root: DataRoot):
        self.root = root

    def handle_output(self, context: dg.OutputContext, obj: Dataset) -> None:
        path = write_dataset(self.root, obj)
        context.add_output_metadata({"path": dg.MetadataValue.path(str(path))})

    def load_input(self, context: dg.InputContext) -> Dataset:
        return read_dataset(self.root)


@dg.io_manager(required_resource_keys={"ilsg"}, description="Small values as JSON under lake/assets/.")
def json_io(init_context) -> JsonIOManager:
    return JsonIOManager(init_context.resources.ilsg.root())


@dg.io_manager(required_resource_keys={"ilsg"}, description="The MDP dataset under lake/mdp_dataset/.")
def dataset_io(init_context) -> DatasetIOManager:
    return DatasetIOManager(init_context.resources.ilsg.root())


@dg.definitions
def resources() -> dg.Definitions:
    return dg.Definitions(resources={"json_io": json_io, "dataset_io": dataset_io})
