"""The paper's mask bank for the proprioception net (paper 2.3, 3.3)."""

import numpy as np

from estimators import SensorLayout, mask_bank_size, paper_mask_bank


def test_mask_bank_sizes_are_exact():
    assert mask_bank_size(4) == 150
    assert mask_bank_size(6) == 630
    assert mask_bank_size(2, sets=4) == 120
    rng = np.random.default_rng(0)
    assert paper_mask_bank(SensorLayout(("RF", "LB", "VI", "SB"), (10,) * 4), rng).shape == (150, 40)
    assert paper_mask_bank(SensorLayout(tuple("ABCDEF"), (10,) * 6), rng).shape == (630, 60)
    assert paper_mask_bank(SensorLayout(("RF", "LB"), (20, 20)), rng, sets=4).shape == (120, 40)


def test_paper_mask_bank_follow_the_papers_combination_rule():
    layout = SensorLayout(("RF", "LB"), (20, 20))
    masks = paper_mask_bank(layout, np.random.default_rng(3), sets=4)
    slices = layout.slices()
    blocks = masks.reshape(4, 3, 10, 40)  # set, pattern (1..3), level
    for st in range(4):
        for p, pattern in enumerate(range(1, 4)):
            for level in range(10):
                mask = blocks[st, p, level]
                for j, sl in enumerate(slices):
                    zeroed = mask[sl].sum()
                    assert zeroed == (2 * level if pattern >> j & 1 else 0)
        # a muscle's level-i copy is the same file in every pattern that masks it
        np.testing.assert_array_equal(blocks[st, 0, :, slices[0]], blocks[st, 2, :, slices[0]])
        np.testing.assert_array_equal(blocks[st, 1, :, slices[1]], blocks[st, 2, :, slices[1]])
    assert not blocks[:, :, 0].any()  # level 0 %: unmasked copies, as in the paper
    assert not np.array_equal(blocks[0], blocks[1])  # the extra sets are new draws
    np.testing.assert_array_equal(masks, paper_mask_bank(layout, np.random.default_rng(3), sets=4))
