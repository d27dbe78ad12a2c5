"""The RL task over B environments: episodes, actions, observations, rewards, seeded streams."""
