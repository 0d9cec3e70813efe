"""The application layer, in rooms (docs/design.md section 8): cli, interactive, viewer, measure,
observe, files."""
