"""ctxjax: context-based people motion prediction in JAX (library package)."""
