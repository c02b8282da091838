"""Can the policy's instruction features tell the first colour of a push_buttons order from the
second and third? A probe of the text side alone, no images.

push_buttons names one to three colours in order (156 orders, 120 of them with all three of
the scene's buttons); a policy that does not bind "the first colour named" presses a named
button, but not the first one. Here a readout of three learned queries (one per rank), each
attending over the instruction's frozen token features through a trained linear map (as the
policy's visual tokens attend over them), predicts the colour at each rank. It is trained on
``--train`` instructions drawn like a dataset's (an order and a template each) and tested on
every three-colour order it never saw. If this readout generalises, the features carry the
order and what fails is elsewhere (finding the button of that colour, or the network's use of
the words).

    uv run python benchmarks/instruction_order_probe.py [--train 100] [--seeds 3] [--positions]

Axes: b instructions, r ranks (3), t tokens, d width.
"""

from __future__ import annotations

import argparse
import random

import torch
import torch.nn.functional as F
from torch import nn

from rvaf_model.encoders.text_encoder import make_text_encoder
from rvaf_sim.tasks.suite.push_buttons import PALETTE, SEQUENCES, TEMPLATES

RANKS = 3
WIDTH = 128  # the quickstart preset's token width
STEPS = 1500
BATCH = 16


def instruction(sequence: tuple[str, ...], template: str) -> str:
    """The task's own wording (``PushButtons.instruction``)."""
    return template.format(", then the ".join(f"{colour} button" for colour in sequence))


class RankReadout(nn.Module):
    """Per rank, one learned query attending over the projected instruction tokens."""

    def __init__(self, text_dim: int, tokens: int, positions: bool) -> None:
        super().__init__()
        self.project = nn.Linear(text_dim, WIDTH)
        self.queries = nn.Parameter(torch.randn(RANKS, WIDTH) * 0.1)
        self.position = nn.Parameter(torch.randn(tokens, WIDTH) * 0.02) if positions else None
        self.classify = nn.Linear(WIDTH, len(PALETTE))

    def forward(self, text: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        keys = self.project(text)  # (b, t, d)
        if self.position is not None:
            keys = keys + self.position
        scores = torch.einsum("rd,btd->brt", self.queries, keys) / WIDTH**0.5
        weights = scores.masked_fill(~mask[:, None], float("-inf")).softmax(-1)  # (b, r, t)
        return self.classify(weights @ keys)  # (b, r, colours)


def labels(orders: list[tuple[str, ...]]) -> torch.Tensor:
    """(b, r) colour indices, −100 past an order's length (ignored by the loss)."""
    out = torch.full((len(orders), RANKS), -100)
    for i, order in enumerate(orders):
        for rank, colour in enumerate(order):
            out[i, rank] = PALETTE.index(colour)
    return out


def run(train_size: int, seed: int, positions: bool, encoder) -> dict[str, float]:
    pairs = [(order, template) for order in SEQUENCES for template in TEMPLATES]
    draw = random.Random(seed)
    train = [draw.choice(pairs) for _ in range(train_size)]
    seen = {order for order, _ in train}
    test = [(o, t) for o, t in pairs if len(o) == RANKS and o not in seen]
    train_text, train_mask = encoder.encode([instruction(o, t) for o, t in train])
    test_text, test_mask = encoder.encode([instruction(o, t) for o, t in test])
    train_labels, test_labels = labels([o for o, _ in train]), labels([o for o, _ in test])
    torch.manual_seed(seed)
    readout = RankReadout(encoder.dim, encoder.max_tokens, positions)
    optimiser = torch.optim.Adam(readout.parameters(), lr=3e-3, weight_decay=1e-4)
    generator = torch.Generator().manual_seed(seed)
    for _ in range(STEPS):
        batch = torch.randint(0, len(train), (BATCH,), generator=generator)
        logits = readout(train_text[batch], train_mask[batch])
        loss = F.cross_entropy(
            logits.flatten(0, 1), train_labels[batch].flatten(), ignore_index=-100
        )
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        predicted = readout(test_text, test_mask).argmax(-1)  # (b, r)
    return {
        "unseen_orders": float(len({o for o, _ in test})),
        "first": float((predicted[:, 0] == test_labels[:, 0]).float().mean()),
        "all_three": float((predicted == test_labels).all(1).float().mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--train", type=int, default=100, help="training instructions")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--positions", action="store_true", help="add learned token positions")
    args = parser.parse_args()
    encoder = make_text_encoder("minilm", max_tokens=24)  # the suite preset's text tokens
    print("| seed | unseen three-colour orders | first colour right % | all three right % |")
    print("|---:|---:|---:|---:|")
    for seed in range(args.seeds):
        result = run(args.train, seed, args.positions, encoder)
        print(
            f"| {seed} | {result['unseen_orders']:.0f} | {100 * result['first']:.1f} "
            f"| {100 * result['all_three']:.1f} |"
        )


if __name__ == "__main__":
    main()
