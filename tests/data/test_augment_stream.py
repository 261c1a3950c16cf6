"""ShardStream with augmentation and without visual prompt: off is byte-identical to the
plain drawing path, on changes only images and questions, exactly reproducible by index."""

import dataclasses

import numpy as np

from crayon_jax.data import loader
from crayon_jax.data.augment import Augment
from crayon_jax.prompts import draw, templates, text

_FIELDS = [f.name for f in dataclasses.fields(loader.Batch)]
_AUG = Augment(mask_answer_frac=0.5, noise_frac=0.5)


def _reference(st: loader.ShardStream, b: loader.Batch):
    """Image and question of each sample as the loader made them before augmentation existed:
    the stored render with its stored prompt drawn, the stored question of the level."""
    imgs, qs = [], []
    for (s, r), lv in zip(b.index, b.level, strict=True):
        sh = st._rows(int(s))
        sample = {k: sh[k][r] for k in sh}
        imgs.append(draw.draw_prompt(sample["rgb"], loader.prompt_of(sample), str(lv)))
        qs.append(str(sample[f"question_{lv}"]))
        # the stored question is what question_for rebuilds (what the noise path uses)
        task = "pull" if sample["task_sign"] > 0 else "push"
        assert qs[-1] == text.question_for(loader.prompt_of(sample), str(lv), task)
    return np.stack(imgs), np.array(qs)


def test_off_is_byte_identical_and_on_changes_only_images_and_questions(debug_dataset):
    out, _ = debug_dataset
    plain = loader.ShardStream(out, 4, level="mixed", seed=3)
    off = loader.ShardStream(out, 4, level="mixed", seed=3, augment=Augment())
    on = loader.ShardStream(out, 4, level="mixed", seed=3, augment=_AUG)
    n = 2 * plain.batches_per_epoch
    changed_img = changed_q = 0
    for b, o, a in zip(plain.batches(stop=n), off.batches(stop=n), on.batches(stop=n),
                       strict=True):
        img, q = _reference(plain, b)
        np.testing.assert_array_equal(b.image, img)
        np.testing.assert_array_equal(b.question, q)
        for k in _FIELDS:
            np.testing.assert_array_equal(o[k], b[k], err_msg=k)
            if k not in ("image", "question"):
                np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        changed_img += int(np.any(a.image != b.image, axis=(1, 2, 3)).sum())
        changed_q += int(np.sum(a.question != b.question))
        assert all(templates.MASK in x for x, y in zip(a.question, b.question, strict=True)
                   if x != y and "hints" not in x)
    assert changed_img > 0 and changed_q > 0
    # Exact by batch index: started mid-run or asked for one batch, the same augmentation.
    again = list(on.batches(start=3, stop=5))
    for i, x in zip((3, 4), again, strict=True):
        y = on.batch(i)
        for k in ("image", "question"):
            np.testing.assert_array_equal(x[k], y[k])
        ref = next(loader.ShardStream(out, 4, level="mixed", seed=3,
                                      augment=_AUG).batches(start=i))
        np.testing.assert_array_equal(ref.image, x.image)
        np.testing.assert_array_equal(ref.question, x.question)
    # The fixed evaluation sets are never augmented.
    for x, y in zip(on.take(8), plain.take(8), strict=True):
        np.testing.assert_array_equal(x.image, y.image)
        np.testing.assert_array_equal(x.question, y.question)


def test_no_visual_prompt_gives_the_clean_render(debug_dataset):
    out, _ = debug_dataset
    plain = loader.ShardStream(out, 4, level="d", seed=0)
    clean = loader.ShardStream(out, 4, level="d", seed=0, visual_prompt=False)
    for b, c in zip(plain.batches(stop=2), clean.batches(stop=2), strict=True):
        for (s, r), img in zip(c.index, c.image, strict=True):
            np.testing.assert_array_equal(img, clean._rows(int(s))["rgb"][r])
        assert np.any(b.image != c.image)
        for k in _FIELDS:
            if k != "image":
                np.testing.assert_array_equal(c[k], b[k], err_msg=k)
