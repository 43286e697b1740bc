"""Which network's implicit reward f(s, a) is computed, and against which reference: decided here, once.

The generator's contrast (training) and the generator's decoding score each compute an implicit reward f of one
network against a reference (policy/contrast.py, `Contrast.implicit_reward`). Which networks those are follows from
`contrastive.reference`, the stage and the stage's contrast weight. The config's checks and derived defaults
(`ContrastiveConsistencyConfig._resolve_defaults`, `_check_combinations`), the model's losses and decoding scores
(policy/model.py) and the inference export (policy/checkpointing.py) all read `scoring_choice(config)`.

Networks are named as the model's attributes: "generator" (online), "ema", "reference" (the teacher stage's frozen
snapshot), "teacher" (a student's frozen teacher); a reference "scored" is the scored network itself under another
condition (the "amateur" and "unconditional" references).
"""

from dataclasses import dataclass

# References that are the scored network itself under another condition.
SELF_REFERENCES = ("amateur", "unconditional")


@dataclass(frozen=True)
class Reward:
    """One implicit reward: `scored` queried with the one-step head g(x, sigma, sigma_min) when `one_step` (a
    student's) or else with the denoiser head g(x, sigma, sigma), against `reference` with its own head."""

    scored: str
    one_step: bool
    reference: str
    reference_one_step: bool


@dataclass(frozen=True)
class ScoringChoice:
    """training: the reward the generator's contrastive loss trains; decoding: the reward that scores candidates.
    self_reference: the reference is the scored network under another condition (needs quality conditioning);
    generator_scores: `decoding.score=generator|both` is possible (f is trained and its reference is not the EMA,
    which is the inference network itself); frozen_snapshot: the teacher stage keeps a frozen snapshot of the
    generator as the reference; decodes_with_teacher: decoding reads a student's frozen teacher (an inference export
    keeps it)."""

    training: Reward
    decoding: Reward
    self_reference: bool
    generator_scores: bool
    frozen_snapshot: bool
    decodes_with_teacher: bool


def scoring_choice(config) -> ScoringChoice:
    """The scoring choice of a `ContrastiveConsistencyConfig` (read live: call it after any change of the config).

    A student (distill stage) that does not train the contrast itself (its weight is 0) with a self reference is
    scored by its frozen teacher's f, which needs no other network; otherwise decoding scores with the EMA of the
    network the contrast trains, with the same head and reference as training.
    """
    c = config.contrastive
    distill = config.stage == "distill"
    self_reference = c.reference in SELF_REFERENCES
    trains = config.uses_generator_contrast
    teacher_scores = distill and trains and config.generator_contrast_weight == 0 and self_reference
    training = _reward("generator", distill, c.reference, distill)
    decoding = _reward("teacher", False, c.reference, distill) if teacher_scores else _reward(
        "ema", distill, c.reference, distill)  # fmt: skip
    reads_generator_score = config.decoding.score in ("generator", "both")
    return ScoringChoice(
        training=training,
        decoding=decoding,
        self_reference=self_reference,
        generator_scores=trains and c.reference != "ema",
        frozen_snapshot=trains and c.reference == "frozen" and not distill,
        decodes_with_teacher=reads_generator_score and "teacher" in (decoding.scored, decoding.reference),
    )


def _reward(scored: str, one_step: bool, reference: str, distill: bool) -> Reward:
    """`scored`'s reward against the network `reference` names: itself, the EMA (both with the scored head), or the
    frozen snapshot / a student's teacher, in distribution with their denoiser head."""
    if reference in SELF_REFERENCES:
        return Reward(scored, one_step, "scored", one_step)
    if reference == "ema":
        return Reward(scored, one_step, "ema", one_step)
    return Reward(scored, one_step, "teacher" if distill else "reference", False)
