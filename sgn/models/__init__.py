"""SGN models: ``build_model(cfg)``, ``count_parameters(model)`` and the building blocks."""

from sgn.models.sgn import SGN, build_model, count_parameters, load_config

__all__ = ["SGN", "build_model", "count_parameters", "load_config"]
