"""One settings object for every service (pydantic-settings, env prefix ``HDT_``).

Values come from, in order of precedence: keyword arguments, ``HDT_*``
environment variables, an optional TOML file (``HDT_CONFIG=path.toml``), defaults.
Lists (endpoints) are comma-separated in the environment:
``HDT_ZENOH_CONNECT=tcp/127.0.0.1:7447,tcp/10.0.0.2:7447``.

A service extends :class:`Settings` with one section of its own (a pydantic model named after
the service, e.g. ``SimTwinSettings.simtwin``), set from the environment with a double
underscore (``HDT_SIMTWIN__RATE_HZ=30``) or from a ``[simtwin]`` table of the TOML file; so
every service has one settings object, printed whole at start.
"""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

from pydantic import Field, field_validator
from pydantic_settings import (
    BaseSettings,
    NoDecode,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
S = TypeVar("S", bound="Settings")


class Settings(BaseSettings):
    """Effective configuration of an hdt process.

    Attributes:
        cell: workstation name, the second element of every key (``hdt/<cell>/...``).
        zenoh_mode: ``peer`` (default, embedded) or ``client`` (through a router).
        zenoh_listen: endpoints this process listens on (the twin service / demo
            listens on ``tcp/127.0.0.1:7447`` in the embedded default).
        zenoh_connect: endpoints to connect to (every other service connects
            to the twin's endpoint, or to ``tcp/zenoh:7447`` in compose).
        zenoh_multicast_scouting: off by default, so tests and demos never
            find strangers on the network.
        skeleton_stale_s: a human skeleton older than this is "unknown and close".
        stale_s: default staleness limit for other streams, seconds.
        max_payload_bytes: larger payloads are dropped as oversize.
        stale_limits: per-stream staleness limits in seconds overriding the two above,
            by stream name (``skeleton``, ``object_pose``, ``robot_state``, ``safety``...),
            e.g. ``HDT_STALE_LIMITS='{"robot_state": 0.2}'``.
        twin_history: messages kept per key in the twin's history ring buffers.
        twin_max_streams: keys the twin's state keeps at most; a new key evicts the longest-silent
            stale one, and is refused (counted ``stream_limit``) while every kept stream is fresh.
        twin_forget_after_s: a stale stream silent this long (seconds) leaves the state and the snapshot.
    """

    model_config = SettingsConfigDict(env_prefix="HDT_", extra="ignore", env_nested_delimiter="__")

    cell: str = "cell0"
    zenoh_mode: Literal["peer", "client"] = "peer"
    zenoh_listen: Annotated[list[str], NoDecode] = Field(default_factory=list)
    zenoh_connect: Annotated[list[str], NoDecode] = Field(default_factory=list)
    zenoh_multicast_scouting: bool = False
    skeleton_stale_s: float = 0.5
    stale_s: float = 2.0
    max_payload_bytes: int = 1 << 20
    stale_limits: dict[str, float] = Field(default_factory=dict)
    twin_history: int = 256
    twin_max_streams: int = Field(256, ge=1)
    twin_forget_after_s: float = Field(60.0, gt=0.0)
    data_dir: Path = Path("runs")

    @field_validator("zenoh_listen", "zenoh_connect", mode="before")
    @classmethod
    def _split_endpoints(cls, v: Any) -> Any:
        if isinstance(v, str):
            v = v.strip()
            if v.startswith("["):
                return json.loads(v)
            return [e.strip() for e in v.split(",") if e.strip()]
        return v

    @field_validator("cell")
    @classmethod
    def _cell_is_one_chunk(cls, v: str) -> str:
        if not v or any(c in v for c in "/*$?#") or v.strip() != v:
            raise ValueError(f"cell must be one non-empty key chunk without / * $ ? #, got {v!r}")
        return v

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        sources: list[PydanticBaseSettingsSource] = [init_settings, env_settings]
        toml = os.environ.get("HDT_CONFIG")
        if toml:
            sources.append(TomlConfigSettingsSource(settings_cls, toml_file=config_file(toml)))
        return tuple(sources)

    def describe(self) -> str:
        """One line per setting (one per field of a service's section), for the start-up banner of every service."""
        lines = []
        for k, v in self.model_dump().items():
            if _is_section(type(self), k):
                lines += [f"  {k}.{sk} = {sv!r}" for sk, sv in v.items()]
            else:
                lines.append(f"  {k} = {v!r}")
        return "\n".join(lines)

    def extend(self, cls: type[S], **sections: Any) -> S:
        """These settings as the service settings ``cls`` (a subclass), with ``sections`` given (else from the env)."""
        return cls(**self.model_dump(), **sections)


class ConfigFileError(ValueError):
    """``HDT_CONFIG`` names a file that is missing or not TOML; the message names it."""


def config_file(name: str) -> Path:
    """The TOML file ``HDT_CONFIG`` names, checked: a missing or malformed file is an error, never ignored."""
    path = Path(name)
    try:
        tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigFileError(f"HDT_CONFIG={name}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigFileError(f"HDT_CONFIG={name}: cannot read it as text ({getattr(e, 'strerror', None) or e})"
                              ) from None  # fmt: skip
    except tomllib.TOMLDecodeError as e:
        raise ConfigFileError(f"HDT_CONFIG={name}: not valid TOML ({e})") from None
    return path


def _is_section(cls: type[Settings], name: str) -> bool:
    """A field that is a service's section (a pydantic model), printed field by field."""
    from pydantic import BaseModel

    ann = cls.__pydantic_fields__[name].annotation
    return isinstance(ann, type) and issubclass(ann, BaseModel)


def validation_message(e: Exception) -> str:
    """One line from a pydantic ``ValidationError`` (``field: message``), or ``str(e)`` for any other error."""
    errors = getattr(e, "errors", None)
    if not callable(errors):
        return str(e)
    err = errors()[0]
    return f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']}"
