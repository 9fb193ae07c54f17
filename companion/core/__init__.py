"""The domain core that sim imports too: mission, grid, power, policy files, errors."""
