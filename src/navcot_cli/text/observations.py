"""What an option shows the agent: its view's caption, the view's image, or both (`--observations`).

    captions  B. turn left to <a kitchen with a sofa>                         (NavCoT; the default)
    images    B. turn left to <|view:SCAN/VIEWPOINT/VIEW|>
    both      B. turn left to <a kitchen with a sofa> <|view:SCAN/VIEWPOINT/VIEW|>

A prompt never holds pixels: `<|view:scan/viewpoint/view|>` names the image of the discretized view
that looks at the option (from the agent's viewpoint, as its caption is), in a folder of views
(`env.views`). A vision backend (`models.hf_vision`) swaps each marker for its processor's image
tokens and the image, resized to `--image-size`; build-sft lists the views a prompt shows in its
record's `images`. The History field stays text (the direction alone, with images), and so does the
in-context example.
"""

from __future__ import annotations

from ..errors import NavcotError

OBSERVATIONS = ("captions", "images", "both")
DEFAULT_IMAGE_SIZE = 224  # pixels of a view's longer side when it reaches the model


def check_observations(observations: str, image_size: int) -> None:
    if observations not in OBSERVATIONS:
        raise NavcotError(f"unknown --observations {observations!r} (choose from {', '.join(OBSERVATIONS)})")
    if observations != "captions" and not 8 <= image_size <= 4096:
        raise NavcotError(f"--image-size must be 8..4096 pixels, got {image_size}")
