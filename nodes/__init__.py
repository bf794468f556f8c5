"""One module per node, binding drivers and algorithms to topics. Each node is registered as an
entry point in the `prospect_flow.nodes` group (pyproject.toml), where `prospect node NAME` finds it."""
