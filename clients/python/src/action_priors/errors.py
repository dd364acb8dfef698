"""Exceptions raised by the client: one per gRPC status code that callers act on."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import grpc

__all__ = [
    "ActionPriorsError",
    "AlreadyExists",
    "Cancelled",
    "DataLoss",
    "FailedPrecondition",
    "InvalidArgument",
    "NotFound",
    "OutOfRange",
    "PermissionDenied",
    "ResourceExhausted",
    "Unauthenticated",
    "Unavailable",
]


class ActionPriorsError(Exception):
    """A call failed: ``code`` is the gRPC status code, ``message`` the server's text.

    Catch a subclass (``NotFound``, ``InvalidArgument``, ...) for one code, or
    this class for all of them. Codes without a subclass raise this class.
    """

    code: grpc.StatusCode

    def __init__(self, code: grpc.StatusCode, message: str) -> None:
        super().__init__(f"{code.name}: {message}")
        self.code = code
        self.message = message


class Cancelled(ActionPriorsError):
    """CANCELLED: the call was cancelled, e.g. a run cancelled while watched."""


class InvalidArgument(ActionPriorsError):
    """INVALID_ARGUMENT: the request was malformed; the message names the field."""


class NotFound(ActionPriorsError):
    """NOT_FOUND: no such domain, policy or run."""


class AlreadyExists(ActionPriorsError):
    """ALREADY_EXISTS: a conflicting domain definition or reuse of a policy id."""


class PermissionDenied(ActionPriorsError):
    """PERMISSION_DENIED: the token may not make this call."""


class ResourceExhausted(ActionPriorsError):
    """RESOURCE_EXHAUSTED: a quota or server resource is used up."""


class FailedPrecondition(ActionPriorsError):
    """FAILED_PRECONDITION: the call does not fit the current state."""


class OutOfRange(ActionPriorsError):
    """OUT_OF_RANGE: a request over a size limit (bytes, keys, entries)."""


class DataLoss(ActionPriorsError):
    """DATA_LOSS: the server found its store corrupt."""


class Unavailable(ActionPriorsError):
    """UNAVAILABLE: the server cannot be reached."""


class Unauthenticated(ActionPriorsError):
    """UNAUTHENTICATED: a token is missing or wrong."""


_BY_CODE: dict[grpc.StatusCode, type[ActionPriorsError]] = {
    grpc.StatusCode.CANCELLED: Cancelled,
    grpc.StatusCode.INVALID_ARGUMENT: InvalidArgument,
    grpc.StatusCode.NOT_FOUND: NotFound,
    grpc.StatusCode.ALREADY_EXISTS: AlreadyExists,
    grpc.StatusCode.PERMISSION_DENIED: PermissionDenied,
    grpc.StatusCode.RESOURCE_EXHAUSTED: ResourceExhausted,
    grpc.StatusCode.FAILED_PRECONDITION: FailedPrecondition,
    grpc.StatusCode.OUT_OF_RANGE: OutOfRange,
    grpc.StatusCode.DATA_LOSS: DataLoss,
    grpc.StatusCode.UNAVAILABLE: Unavailable,
    grpc.StatusCode.UNAUTHENTICATED: Unauthenticated,
}


def from_rpc_error(error: grpc.RpcError) -> ActionPriorsError:
    """The exception for a failed call (``grpc.RpcError`` raised by a stub)."""
    code = error.code() if isinstance(error, grpc.Call) else grpc.StatusCode.UNKNOWN
    message = error.details() if isinstance(error, grpc.Call) else str(error)
    return _BY_CODE.get(code, ActionPriorsError)(code, message or "")


@contextmanager
def translated() -> Iterator[None]:
    """Re-raises a ``grpc.RpcError`` from the block as an ``ActionPriorsError``."""
    try:
        yield
    except grpc.RpcError as error:
        raise from_rpc_error(error) from error

