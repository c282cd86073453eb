"""triplebus wire contract: message types, topic builders, schema version, JSON Schema export.

Depends on msgspec only, so every process (and any third-party tool) can import it cheaply.
"""

from triplebus.schemas import topics
from triplebus.schemas._messages import *  # noqa: F403  (re-export; see _messages.__all__)
from triplebus.schemas._messages import __all__ as _message_names
from triplebus.schemas._schema import all_message_types, json_schema, schema_name

__all__ = [*_message_names, "all_message_types", "json_schema", "schema_name", "topics"]
