"""The task above the robot interface: session, runner, log, monitor (any backend)."""
