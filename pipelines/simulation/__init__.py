"""The simulation stage: the SUMO scenario on a site (`scenario`; the site's network is
`pipelines.sites.network`, the demand model `pipelines.demand`), one controlled episode with the
safety law (`harness`), communication faults (`faults`), the controllers (`controllers/`), the
gymnasium environment (`gym_env`), SUMO's SSM cross-check (`ssm`) and the harness benchmark."""
