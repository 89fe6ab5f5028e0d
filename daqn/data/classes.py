"""The image classes of the rock-paper-scissors game: three hands and the background (no hand)."""

CLASSES = ("rock", "paper", "scissors", "background")
HANDS = CLASSES[:3]  # class index = the game's hand index (0 rock, 1 paper, 2 scissors)
