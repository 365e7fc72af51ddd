"""Run configurations: each file defines get_config() -> ctxjax.config.Config."""
