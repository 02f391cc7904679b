"""Messages, codecs and links between the plant and controller processes.

``transport`` imports neither ``plant`` nor ``controller``: both of those import it.
"""

from transport.messages import Command, DecodeError, MessageError, State

__all__ = ["Command", "DecodeError", "MessageError", "State"]
