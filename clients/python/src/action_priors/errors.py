"""Exceptions raised by the client: one per gRPC status code that callers act on."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import grpc
from google.rpc import error_details_pb2
from grpc_status import rpc_status

__all__ = [
    "ActionPriorsError",
    "Resource",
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


@dataclass(frozen=True)
class Resource:
    """What a ``NOT_FOUND`` or ``ALREADY_EXISTS`` is about (``google.rpc.ResourceInfo``)."""

    type: str
    """``domain``, ``policy`` or ``run``."""
    name: str
    """The domain's name, the policy's or run's id."""
    owner: str = ""
    """The domain a policy belongs to; empty otherwise."""


class ActionPriorsError(Exception):
    """A call failed: ``code`` is the gRPC status code, ``message`` the server's text.

    Catch a subclass (``NotFound``, ``InvalidArgument``, ...) for one code, or
    this class for all of them. Codes without a subclass raise this class.

    ``field`` is the request field at fault, as the status details name it
    (a ``google.rpc.BadRequest`` field violation, or the subject of a
    ``google.rpc.PreconditionFailure``), e.g. ``"weight"`` or
    ``"entries[1].best_actions"``; None when the server named none.
    ``resource`` is what was not found or exists already, else None.
    """

    code: grpc.StatusCode
    """The gRPC status code, e.g. ``grpc.StatusCode.NOT_FOUND``."""
    message: str
    """The server's text."""
    field: str | None
    """The request field at fault, e.g. ``"weight"``; None when the server named none."""
    resource: Resource | None
    """What was not found or exists already, else None."""

    def __init__(
        self,
        code: grpc.StatusCode,
        message: str,
        field: str | None = None,
        resource: Resource | None = None,
    ) -> None:
        super().__init__(f"{code.name}: {message}")
        self.code = code
        self.message = message
        self.field = field
        self.resource = resource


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
    """UNAVAILABLE: the server, or its database, cannot be reached or take
    the call now; retrying later is safe (a retried policy counts once)."""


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


def _details(error: grpc.Call) -> tuple[str | None, Resource | None]:
    """The field and resource that the ``grpc-status-details-bin`` trailer names."""
    try:
        status = rpc_status.from_call(error)
    except ValueError:
        # Details that disagree with the status line: read none.
        return None, None
    field: str | None = None
    resource: Resource | None = None
    for detail in status.details if status is not None else []:
        if detail.Is(error_details_pb2.BadRequest.DESCRIPTOR) and field is None:
            bad_request = error_details_pb2.BadRequest()
            detail.Unpack(bad_request)
            if bad_request.field_violations:
                field = bad_request.field_violations[0].field
        elif detail.Is(error_details_pb2.PreconditionFailure.DESCRIPTOR) and field is None:
            failure = error_details_pb2.PreconditionFailure()
            detail.Unpack(failure)
            if failure.violations:
                field = failure.violations[0].subject
        elif detail.Is(error_details_pb2.ResourceInfo.DESCRIPTOR):
            info = error_details_pb2.ResourceInfo()
            detail.Unpack(info)
            resource = Resource(info.resource_type, info.resource_name, info.owner)
    return field, resource


def from_rpc_error(error: grpc.RpcError) -> ActionPriorsError:
    """The exception for a failed call (``grpc.RpcError`` raised by a stub)."""
    if not isinstance(error, grpc.Call):
        return ActionPriorsError(grpc.StatusCode.UNKNOWN, str(error))
    code = error.code()
    field, resource = _details(error)
    return _BY_CODE.get(code, ActionPriorsError)(code, error.details() or "", field, resource)


@contextmanager
def translated() -> Iterator[None]:
    """Re-raises a ``grpc.RpcError`` from the block as an ``ActionPriorsError``."""
    try:
        yield
    except grpc.RpcError as error:
        raise from_rpc_error(error) from error

