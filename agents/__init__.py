"""The agent process and the parts it runs: observation, policies, tasks, battery."""
