"""The ``ALICE_<SECTION>__<KEY>`` variables of an environment as nested tables, read by
pydantic-settings' environment source (``alice.service.settings.load_settings`` imports this
module only when such variables are set: pydantic-settings is ~60 ms of imports that a
daemon configured by its file alone does not pay)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, cast

from pydantic.fields import FieldInfo
from pydantic_settings import BaseSettings, EnvSettingsSource, SettingsError

from alice.errors import ConfigError
from alice.service.settings import ENV_NESTING, ENV_PREFIX, AliceSettings, setting_variables

__all__ = ["SettingVariables", "read_setting_variables"]


class SettingVariables(EnvSettingsSource):
    """The ``ALICE_<SECTION>__<KEY>`` variables of ``environ`` as nested tables.

    pydantic-settings' environment source, given the mapping to read, keeping only names
    with a section (``ALICE_API_TOKEN`` is not a setting). A list or table that is not valid
    JSON is left as the string it is, for the model to refuse naming the field.
    """

    def __init__(self, environ: Mapping[str, str]) -> None:
        # the source only reads the model's fields and config: any pydantic model will do
        model = cast(type[BaseSettings], AliceSettings)
        super().__init__(model, env_prefix=ENV_PREFIX, env_nested_delimiter=ENV_NESTING)
        self.env_vars = {k.lower(): v for k, v in setting_variables(environ).items()}

    def decode_complex_value(self, field_name: str, field: FieldInfo, value: Any) -> Any:
        try:
            return super().decode_complex_value(field_name, field, value)
        except ValueError:
            return value


def read_setting_variables(environ: Mapping[str, str], source: str) -> dict[str, Any]:
    """The tables of ``environ``'s setting variables; ``ConfigError`` naming ``source`` when
    pydantic-settings refuses them."""
    try:
        return SettingVariables(environ)()
    except SettingsError as exc:
        raise ConfigError(f"{source}: ALICE_ environment variables: {exc}") from None
