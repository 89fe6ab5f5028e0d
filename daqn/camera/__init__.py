"""The robot's camera side of the game (python -m daqn.camera).

source   opening a camera index, a video file or a stream URL
capture  the `capture` command: labelled photos into the folder layout env.images.path reads
play     the `play` command: a trained policy picks its hand for every live frame
"""
