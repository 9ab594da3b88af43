"""wayguide message schemas, bound to Zenoh key expressions (see README.md here)."""

from schemas.base import Message
from schemas.keys import TOPICS, decode_for_key, key, topic_for_key
from schemas.messages import *  # noqa: F401,F403  (the message classes are the package's API)

__all__ = ["Message", "TOPICS", "decode_for_key", "key", "topic_for_key"]
