"""The PABAL roles: actor, buffer, learner, parameter owner and evaluator, one class per file."""
