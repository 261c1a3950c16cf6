"""Protocol constants shared by sim, prompts and model (PROTOCOL.md)."""

import math

IMAGE_SIZE = 336
FOVY_DEG = 35.0
FOCAL_PX = (IMAGE_SIZE / 2) / math.tan(math.radians(FOVY_DEG / 2))  # ≈ 532.8 px
PRINCIPAL_PX = IMAGE_SIZE / 2  # cx = cy = 168 (continuous pixel coordinates)

# One reason code per trial (PROTOCOL.md §3). The index is the integer stored in Outcome.reason.
REASONS = (
    "ok",
    "unparsed",
    "off_object",
    "no_depth",
    "start_in_collision",
    "no_contact",
    "wrong_link",
    "no_motion",
    "wrong_direction",
    "unstable",
    "not_settled",
)
REASON_ID = {name: i for i, name in enumerate(REASONS)}

TASKS = ("pull", "push")  # pull = open (+1), push = close (-1)
TASK_SIGN = {"pull": 1.0, "push": -1.0}

# Crayon prompts (PROTOCOL.md §6).
STROKE_LENGTH_M = 0.13  # red (-z) and green (-y) strokes end at the projection of P - 0.13 v
MOVE_STROKE_PX = 10.0  # yellow stroke: fixed 10 px toward the projection of P + 0.13 M
STROKE_WIDTH_PX = 5
DOT_RADIUS_PX = 3
# The one prompt-level table: the paper's Input (a)-(d) show the blue dot, then + red (z),
# + green (y), + yellow (M). Drawing, extraction, question texts and L_P's stroke mask read it.
LEVELS = ("a", "b", "c", "d")
STROKES = ("up", "forward", "move")  # red, green, yellow: Prompt.{up,forward,move}_px
LEVEL_STROKES = {lv: STROKES[:i] for i, lv in enumerate(LEVELS)}
COLORS = {  # RGB, exact (no antialiasing)
    "contact": (0, 0, 255),
    "up": (255, 0, 0),
    "forward": (0, 128, 0),
    "move": (255, 255, 0),
}

# surface samples tried per trial by the closed loop's key-frame-2 GT search
# (``task_gt.search_second``; ``crayon-jax eval-tasks --second-candidates``)
SECOND_CANDIDATES = 16
SECOND_MODES = ("search", "carried")  # how key-frame 2's GT is made (``--second``)
EVAL_TASKS = ("pull_regrasp_push", "rotate")  # the closed-loop tasks (``eval-tasks --task``)
TASK_COUNTS = ("feasible", "all")  # which task trials are scored (``eval-tasks --count``)
