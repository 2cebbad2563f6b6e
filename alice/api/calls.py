"""Every call the control API makes of the robot, as one typed value.

Each :class:`RobotControl` call is a pydantic model here, named by its ``call`` field, which
is also the name of the ``Robot`` method that answers it; its other fields are that method's
keyword arguments, and its type parameter is what the method returns. :data:`AnyCall` (a
discriminated union on ``call``) is the one table of calls, and everything that carries a
call is derived from it:

* the process wire (``alice.api.ipc``): a call goes as its JSON (``model_dump``) plus one raw
  blob (the field named by ``blob``, e.g. a template's pixels), its answer as the result
  type's JSON plus a blob (``result_blob``, e.g. a JPEG); nothing is pickled;
* the thread crossing (``alice.api.crossing``): the value itself crosses to the control loop;
* the daemon's dispatch (``alice.api.dispatch``): ``getattr(robot, call.call)(**arguments)``,
  the costly half on a worker thread where the model names one (``prepare`` / ``install``).

Adding a call: a model here (in :data:`AnyCall`) and the ``Robot`` method of the same name.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import (
    TYPE_CHECKING,
    Annotated,
    Any,
    ClassVar,
    Generic,
    Literal,
    Protocol,
    TypeVar,
    get_args,
)

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PositiveInt,
    StrictFloat,
    StrictInt,
    StrictStr,
    TypeAdapter,
    model_validator,
)

from alice.control import (
    ControllerName,
    Health,
    JpegFrame,
    Metric,
    Params,
    Region,
    Status,
)

if TYPE_CHECKING:  # numpy where the pixels become an image only: the API process has none
    import numpy as np
    import numpy.typing as npt

R = TypeVar("R")


class Call(BaseModel, Generic[R]):
    """One robot call; ``R`` is what it returns (see the module docstring).

    Class settings: ``writes`` (an intent: kept reads are dropped around it), ``kept`` (a
    read the API keeps for ``max_age_s``), ``blob`` / ``result_blob`` (the field sent as the
    raw blob of the request / the answer), ``prepare`` / ``install`` (the ``Robot`` methods
    that split the call into a worker-thread half and a control-loop half).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    writes: ClassVar[bool] = False
    kept: ClassVar[bool] = False
    blob: ClassVar[str | None] = None
    result_blob: ClassVar[str | None] = None
    prepare: ClassVar[str | None] = None
    install: ClassVar[str | None] = None
    result: ClassVar[TypeAdapter[Any]]

    call: str  # each call narrows it to its own name, the ``Robot`` method's

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs: Any) -> None:
        super().__pydantic_init_subclass__(**kwargs)
        for base in cls.__mro__:
            meta = getattr(base, "__pydantic_generic_metadata__", None)
            if meta and meta["origin"] is Call and meta["args"]:
                cls.result = TypeAdapter(meta["args"][0])
                return

    def arguments(self) -> dict[str, Any]:
        """The ``Robot`` method's keyword arguments: the fields, as values."""
        return {key: getattr(self, key) for key in type(self).model_fields if key != "call"}

    # ------------------------------------------------------------ the wire
    def to_wire(self) -> tuple[dict[str, Any], bytes]:
        blob = type(self).blob
        head = self.model_dump(mode="json", exclude={blob} if blob else None)
        return head, b"" if blob is None else bytes(getattr(self, blob))

    @classmethod
    def from_wire(cls, head: Mapping[str, Any], blob: bytes) -> Call[Any]:
        """Rebuild a call; a ``pydantic.ValidationError`` or ``ValueError`` if it is wrong."""
        if cls.blob is not None:
            return cls.model_validate({**head, cls.blob: blob})
        if blob:
            raise ValueError(f"{cls.__name__} takes no blob")
        return cls.model_validate(dict(head))

    @classmethod
    def result_to_wire(cls, value: Any) -> tuple[Any, bytes]:
        field = cls.result_blob
        if field is None or value is None:
            return cls.result.dump_python(value, mode="json"), b""
        return cls.result.dump_python(value, mode="json", exclude={field}), getattr(value, field)

    @classmethod
    def result_from_wire(cls, wire: Any, blob: bytes) -> Any:
        field = cls.result_blob
        if field is not None and wire is not None:
            wire = {**wire, field: blob}
        return cls.result.validate_python(wire)


# ---------------------------------------------------------------- read-outs
class GetStatus(Call[Status]):
    call: Literal["status"] = "status"


class GetHealth(Call[Health]):
    call: Literal["health"] = "health"


class GetMetrics(Call[list[Metric]]):
    call: Literal["metrics"] = "metrics"
    kept: ClassVar[bool] = True


class GetLatestJpeg(Call[JpegFrame | None]):
    call: Literal["latest_jpeg"] = "latest_jpeg"
    kept: ClassVar[bool] = True
    result_blob: ClassVar[str | None] = "data"


class GetController(Call[ControllerName]):
    call: Literal["controller"] = "controller"
    kept: ClassVar[bool] = True


class GetParams(Call[Params]):
    call: Literal["params"] = "params"
    kept: ClassVar[bool] = True


# ---------------------------------------------------------------- intents
class SelectController(Call[None]):
    call: Literal["select_controller"] = "select_controller"
    writes: ClassVar[bool] = True
    name: ControllerName


ParamValue = StrictInt | StrictFloat | StrictStr


class SetParams(Call[Params]):
    """The fields to change and their values; the daemon merges them with the values in
    use and validates the result once (``Robot.set_params``)."""

    call: Literal["set_params"] = "set_params"
    writes: ClassVar[bool] = True
    patch: dict[str, ParamValue]


class SetTemplate(Call[None]):
    """A decoded BGR template: its ``shape`` and, as the blob, its pixels."""

    call: Literal["set_template"] = "set_template"
    writes: ClassVar[bool] = True
    blob: ClassVar[str | None] = "pixels"
    prepare: ClassVar[str | None] = "prepare_template"
    install: ClassVar[str | None] = "install_template"
    shape: tuple[PositiveInt, PositiveInt, Literal[3]]
    pixels: bytes = Field(repr=False)

    @model_validator(mode="after")
    def _fits(self) -> SetTemplate:
        h, w, c = self.shape
        if h * w * c != len(self.pixels):
            raise ValueError(
                f"template shape {list(self.shape)} does not fit {len(self.pixels)} bytes"
            )
        return self

    @classmethod
    def of(cls, image: npt.NDArray[np.uint8]) -> SetTemplate:
        import numpy as np  # the first upload's, with OpenCV (alice.api.template_upload)

        pixels = np.ascontiguousarray(image, dtype=np.uint8)
        return cls(shape=pixels.shape, pixels=pixels.tobytes())

    def arguments(self) -> dict[str, Any]:
        import numpy as np  # on the daemon's side, where numpy is loaded anyway

        image = np.frombuffer(self.pixels, np.uint8).reshape(self.shape).copy()
        return {"image": image}


class LockRegion(Call[Region]):
    """Take the template from the newest frame: ``region`` (moved inside the frame by the
    robot) or, with None, a centred default."""

    call: Literal["lock_region"] = "lock_region"
    writes: ClassVar[bool] = True
    region: Region | None = None


class EndEpisode(Call[None]):
    call: Literal["end_episode"] = "end_episode"
    writes: ClassVar[bool] = True


class CentreServos(Call[None]):
    call: Literal["centre_servos"] = "centre_servos"
    writes: ClassVar[bool] = True


class ParkServos(Call[None]):
    call: Literal["park_servos"] = "park_servos"
    writes: ClassVar[bool] = True


AnyCall = Annotated[
    GetStatus
    | GetHealth
    | GetMetrics
    | GetLatestJpeg
    | GetController
    | GetParams
    | SelectController
    | SetParams
    | SetTemplate
    | LockRegion
    | EndEpisode
    | CentreServos
    | ParkServos,
    Field(discriminator="call"),
]

# the table: call name → its model
CALLS: dict[str, type[Call[Any]]] = {
    cls.model_fields["call"].default: cls for cls in get_args(get_args(AnyCall)[0])
}


class ApiControl(Protocol):
    """What the API's routes ask the robot through: one awaited call at a time, which never
    blocks the API's event loop (``alice.api.ipc.RemoteControl``,
    ``alice.api.crossing.LoopCrossingControl``, ``alice.api.crossing.DirectControl``)."""

    async def ask(self, call: Call[R]) -> R: ...


class KeptReads:
    """An :class:`ApiControl` that keeps the ``kept`` reads for ``max_age_s`` and drops them
    around every write, so a client reads its own writes; :meth:`send` carries the call."""

    def __init__(self, *, max_age_s: float) -> None:
        self.max_age_s = max_age_s
        self._kept: dict[str, tuple[float, Any]] = {}

    async def send(self, call: Call[R]) -> R:
        raise NotImplementedError

    async def ask(self, call: Call[R]) -> R:
        kind = type(call)
        if kind.writes:
            self._kept.clear()
            try:
                return await self.send(call)
            finally:
                self._kept.clear()
        if not kind.kept or self.max_age_s <= 0:
            return await self.send(call)
        now_s = time.monotonic()
        kept = self._kept.get(call.call)
        if kept is not None and now_s - kept[0] < self.max_age_s:
            value: R = kept[1]
            return value
        value = await self.send(call)
        self._kept[call.call] = (now_s, value)
        return value
