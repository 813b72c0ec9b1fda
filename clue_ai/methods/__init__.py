"""The Method interface and the registry that discovers methods through entry points."""

from clue_ai.methods.base import Explanation, Method, MethodContext, describe_params, validate_params
from clue_ai.methods.errors import method_error, method_errors
from clue_ai.methods.registry import GROUP, Registration, available_methods, get_method, make_method, registrations

__all__ = [
    "GROUP",
    "Explanation",
    "Method",
    "MethodContext",
    "Registration",
    "available_methods",
    "describe_params",
    "get_method",
    "make_method",
    "method_error",
    "method_errors",
    "registrations",
    "validate_params",
]
