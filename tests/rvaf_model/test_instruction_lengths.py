"""Training refuses instructions that the text encoder would truncate, and the suite's
instructions fit the suite preset."""

from __future__ import annotations

import pytest

from rvaf_model.config import preset
from rvaf_model.encoders.text_encoder import MiniLMTextEncoder
from rvaf_model.training.loop import TrainingError, check_instruction_lengths

# a three-colour order of push_buttons (18 tokens with [CLS] and [SEP])
THREE_BUTTONS = "push down the yellow button, then the green button, then the magenta button"


def test_token_counts_include_the_special_tokens() -> None:
    encoder = MiniLMTextEncoder(max_tokens=16)
    assert encoder.token_counts(["open the drawer", THREE_BUTTONS]) == [5, 18]


def test_an_instruction_longer_than_the_text_tokens_is_refused_with_a_remedy() -> None:
    encoder = MiniLMTextEncoder(max_tokens=preset("quickstart").text_tokens)
    with pytest.raises(TrainingError, match=r"text_tokens=16.*18.*--set text_tokens=24"):
        check_instruction_lengths(["open the drawer", THREE_BUTTONS, THREE_BUTTONS], encoder)


def test_the_suite_preset_keeps_the_longest_suite_instruction_whole() -> None:
    encoder = MiniLMTextEncoder(max_tokens=preset("suite").text_tokens)
    check_instruction_lengths(["open the drawer", THREE_BUTTONS], encoder)
    _, mask = encoder.encode([THREE_BUTTONS])
    assert int(mask.sum()) == 18  # nothing cut
