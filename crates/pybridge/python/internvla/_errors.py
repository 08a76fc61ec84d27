"""The exceptions the internvla runtime raises. Each carries the Rust message unchanged and also
derives from the builtin a caller would expect, so ``except ValueError`` keeps working."""


class Error(Exception):
    """Base class of every error raised by the internvla runtime."""


class InputError(Error, ValueError):
    """An argument with a bad value: wrong shape or length, NaN, unknown camera name."""


class InputTypeError(Error, TypeError):
    """An argument of the wrong type or dtype (a float image, a ``str`` where an array belongs)."""


class BundleError(Error, ValueError):
    """A bundle, embodiment, statistics file or config that is malformed or inconsistent,
    including a checkpoint whose tensors do not match the model (the whole load report)."""


class AssetNotFoundError(Error, FileNotFoundError):
    """A bundle, VLM asset or other file that does not exist."""


class ModelError(Error, RuntimeError):
    """The model refused to run for a reason that is not about the arguments."""


class ServiceError(Error, RuntimeError):
    """The action service: no service of that name, a service of another payload type, a
    transport failure, or the policy failing behind the service."""


class ServiceTimeoutError(ServiceError, TimeoutError):
    """The action service did not reply within the client's ``timeout_ms``: stalled or gone."""


class FollowerError(Error, LookupError):
    """The follower refused a chunk (stale, older than the running one, no actions, no dt) or
    has no action for the time asked (no chunk yet, past the running chunk's last step)."""
