"""The swarm world: config, dynamics, sensing, formation, steering, groups, reward, simulator."""
