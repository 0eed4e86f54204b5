"""The CAN contract of econav: the DBC, frame codecs, E2E protection, SecOC authentication,
the timing constants and the vehicle's dimensions.

Importable with numpy and cantools alone: the onboard controller and the simulator both build on it.
"""
