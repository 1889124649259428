"""Buffers and model files as earlier versions saved them, for the tests that load those."""

import json
import zipfile

from sb3_adrqn.common.buffers import RecurrentSequenceReplayBuffer


def to_version_1_layout(buffer: RecurrentSequenceReplayBuffer, burn_in: bool = True) -> RecurrentSequenceReplayBuffer:
    """
    Give ``buffer``, in place, the attributes of the window layout of buffer files of version 1 and of their pickles:
    ``sequence_length`` counts the burn-in steps too and the stored state is ``store_lstm_states``. Without
    ``burn_in``, also no ``burn_in`` attribute: a buffer pickled before buffers knew their burn-in.
    """
    attributes = vars(buffer)
    attributes["sequence_length"] = buffer.burn_in + buffer.sequence_length
    attributes["store_lstm_states"] = attributes.pop("stored_state")
    if not burn_in:
        del attributes["burn_in"]
    return buffer


def without_saved_attribute(path, name: str, out) -> None:
    """A copy of a model file as an earlier version wrote it: ``name`` missing from its saved attributes."""
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            content = src.read(item.filename)
            if item.filename == "data":
                data = json.loads(content)
                assert name in data
                del data[name]
                content = json.dumps(data).encode()
            dst.writestr(item, content)
