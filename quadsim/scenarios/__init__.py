"""One module per family of scenarios, each with ``build(name) -> Scenario``."""
