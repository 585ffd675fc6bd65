"""Configuration: scenes (YAML, overrides, validation against the schemas in
`schemas/`), sweeps, and the build of a simulation from a validated scene."""
