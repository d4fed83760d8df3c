"""The composition root: the one package that knows every stage (registry, `octo` CLI, `octo batch`)."""
