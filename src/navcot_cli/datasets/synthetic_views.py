"""The synthetic world's view images: what its captions say, drawn as pixels.

`write_views(out / "views", world)` (`navcot data synthetic --views`) writes, for every viewpoint, the
image of each view that looks at a navigable neighbour (the only views an option ever shows) in the
folder-of-views layout (`env.views`: views/{scan}/{viewpoint}/{view}.png). Like the caption of that view,
the image shows the neighbour: its room as the wall colour (one colour per room type, the floor a darker
band) and its object as a shape in the middle (one shape and colour per object). So a model that reads
pixels can tell every option apart as a caption reader can. 64x48 PNGs (the simulator's 4:3), a few KB
each; same world -> byte-identical files.
"""

from __future__ import annotations

from pathlib import Path

from .synthetic_words import OBJECTS, ROOMS

WIDTH, HEIGHT = 64, 48
# one wall colour per room type (ROOMS' order), far apart in hue and brightness
ROOM_COLOURS = [
    (230, 90, 80),
    (90, 150, 230),
    (240, 240, 240),
    (150, 150, 150),
    (120, 200, 110),
    (240, 200, 80),
    (170, 110, 210),
    (80, 210, 210),
    (210, 140, 90),
    (240, 150, 200),
    (160, 210, 240),
    (100, 100, 60),
]
SHAPES = ("square", "disc", "triangle", "cross")
OBJECT_COLOURS = ((20, 20, 20), (255, 255, 255), (200, 0, 0), (0, 0, 160))
assert len(ROOM_COLOURS) == len(ROOMS) and len(SHAPES) * len(OBJECT_COLOURS) == len(OBJECTS)


def object_look(obj: str) -> tuple[str, tuple[int, int, int]]:
    """(shape, colour) of an object: the 16 objects are the 4 shapes x 4 colours."""
    k = OBJECTS.index(obj)
    return SHAPES[k % len(SHAPES)], OBJECT_COLOURS[k // len(SHAPES)]


def render_place(room: str, obj: str):
    """The image of a view that looks at a place of this room type with this object (an RGB PIL image)."""
    from PIL import Image, ImageDraw

    wall = ROOM_COLOURS[ROOMS.index(room)]
    img = Image.new("RGB", (WIDTH, HEIGHT), wall)
    draw = ImageDraw.Draw(img)
    draw.rectangle((0, HEIGHT * 3 // 4, WIDTH, HEIGHT), fill=tuple(c // 2 for c in wall))  # the floor
    shape, colour = object_look(obj)
    x0, y0, x1, y1 = WIDTH // 2 - 12, HEIGHT // 2 - 12, WIDTH // 2 + 12, HEIGHT // 2 + 12
    if shape == "square":
        draw.rectangle((x0, y0, x1, y1), fill=colour)
    elif shape == "disc":
        draw.ellipse((x0, y0, x1, y1), fill=colour)
    elif shape == "triangle":
        draw.polygon([(x0, y1), (x1, y1), ((x0 + x1) // 2, y0)], fill=colour)
    else:
        draw.rectangle((x0, (y0 + y1) // 2 - 4, x1, (y0 + y1) // 2 + 4), fill=colour)
        draw.rectangle(((x0 + x1) // 2 - 4, y0, (x0 + x1) // 2 + 4, y1), fill=colour)
    return img


def write_views(out: Path, world: dict) -> int:
    """views/{scan}/{viewpoint}/{view}.png of every candidate view of `world` ({scan: (graph, rooms, objects)});
    returns how many images."""
    from ..env.geometry import candidates, start_state

    n = 0
    for scan, (g, rooms, objs) in world.items():
        for vp in g.ids:
            folder = out / scan / vp
            folder.mkdir(parents=True, exist_ok=True)
            for c in candidates(g, start_state(scan, vp, 0.0)):  # a candidate's view does not depend on the pose
                j = g.ix(c.viewpoint)
                render_place(rooms[j], objs[j]).save(folder / f"{c.view_index}.png", optimize=False)
                n += 1
    return n
