"""The methods the experiments compare, named once: the learned policies (the algorithms of
`models`) and the baselines, in the order of the paper's Table 4 (CRR first)."""

#: Learned from the MDP dataset (CRR, BC, BCQ) or online in SUMO (TD3); each a registered version.
LEARNED = ("crr", "bc", "bcq", "td3")
#: Controllers that need no training (`pipelines.simulation.controllers`).
BASELINES = ("mpc", "glosa", "idm")
#: E1's methods in the order of the paper's Table 4.
METHODS = (*LEARNED, *BASELINES)
