"""Feature keys shared by dataset frames, observations and server messages."""

IMAGE_EGO = "observation.images.ego"
IMAGE_EXO = "observation.images.exo"
DEPTH_EXO = "observation.depth.exo"
STATE = "observation.state"
ACTION = "action"
SMPL = "motion.smpl"  # 24x3 axis-angle pose + 3 translation = 75
TASK = "task"

VIEW_KEYS = (IMAGE_EGO, IMAGE_EXO, DEPTH_EXO)
VIEW_NAMES = {IMAGE_EGO: "ego", IMAGE_EXO: "exo", DEPTH_EXO: "exo_depth"}
SMPL_DIM = 24 * 3 + 3
FPS = 30

# Keys OmegaDataset adds to a frame (see omega0.data.dataset).
ACTION_IS_PAD = "action_is_pad"  # (H,) bool: the action chunk ran past the episode's end
FUTURE_PREFIX = "future."  # f"future.{view key}": (K, H, W, 3) frames t+1..t+K
FUTURE_IS_PAD = "future_is_pad"  # (K,) bool: future frames clamped at the episode's end
