"""The synthetic world's words: its room types and objects (captions, instructions and view images use them)."""

ROOMS = [
    "kitchen",
    "bedroom",
    "bathroom",
    "hallway",
    "living room",
    "dining room",
    "office",
    "laundry room",
    "closet",
    "staircase",
    "balcony",
    "garage",
]
OBJECTS = [
    "sofa",
    "table",
    "bed",
    "mirror",
    "plant",
    "lamp",
    "painting",
    "sink",
    "fireplace",
    "bookshelf",
    "piano",
    "television",
    "refrigerator",
    "bathtub",
    "desk",
    "chair",
]
