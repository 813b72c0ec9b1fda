"""The Method interface and the registry that discovers methods through entry points."""

from clue_ai.methods.base import Explanation, Method, MethodContext, describe_params, validate_params
from clue_ai.methods.registry import GROUP, available_methods, get_method, make_method

__all__ = [
    "GROUP",
    "Explanation",
    "Method",
    "MethodContext",
    "available_methods",
    "describe_params",
    "get_method",
    "make_method",
    "validate_params",
]
