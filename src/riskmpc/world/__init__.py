"""The simulated world (robot plant, obstacles, static map, range sensor, episode runner).

Kept import-light: ``riskmpc.world.spec`` is pure configuration data."""
