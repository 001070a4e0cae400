"""The service around the runtime: the `pickd` daemon, its control socket, configuration,
systemd notification, logs and record retention. Imports nothing of cli."""
