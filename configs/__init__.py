"""Run configurations: each file defines get_config() -> configs.schema.Config."""
