"""Pure shared code: wave variables, RBF networks, vehicle models, delay models, metrics."""
