"""Small values passed between assets (a model version and its lineage) as JSON files in the
lake, `lake/assets/<key>.json`: readable by people and by any process, whichever executor runs."""

import json

import dagster as dg

from pipelines.atomic import write_text_atomic
from pipelines.paths import DataRoot


class JsonIOManager(dg.ConfigurableIOManager):
    """JSON-able outputs (dicts of versions, metrics) stored under the data root."""

    home: str | None = None

    def _path(self, key: dg.AssetKey):
        return DataRoot.resolve(self.home).lake / "assets" / ("/".join(key.path) + ".json")

    def handle_output(self, context: dg.OutputContext, obj) -> None:
        path = self._path(context.asset_key)
        write_text_atomic(path, json.dumps(obj, indent=2, sort_keys=True, default=str))
        context.add_output_metadata({"value_path": dg.MetadataValue.path(str(path))})

    def load_input(self, context: dg.InputContext):
        path = self._path(context.asset_key)
        if not path.exists():
            raise FileNotFoundError(f"{context.asset_key.to_user_string()} has no value at {path}: materialize it first")
        return json.loads(path.read_text())


@dg.definitions
def resources() -> dg.Definitions:
    return dg.Definitions(resources={"json_io": JsonIOManager()})
