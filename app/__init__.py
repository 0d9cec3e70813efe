"""The application layer: CLI, progressive session, controller, GL viewer, benchmark."""
