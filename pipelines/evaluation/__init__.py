"""The evaluation stage: episodes of (method, scenario, seed) in a process pool (`runs`), short
episodes of a policy during training and tuning (`training_episodes`), the promotion gate
(`promotion`) and the acceptance check of E1's results (`acceptance`)."""
