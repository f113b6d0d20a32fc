import dagster as dg

#: One partition per drop folder in `landing/`; the landing sensor adds them.
drops_partitions = dg.DynamicPartitionsDefinition(name="drops")
