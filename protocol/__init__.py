"""The CAN contract of econav: timing constants now; DBC, codecs and authentication later.

Importable with numpy alone: the onboard controller depends on it.
"""
