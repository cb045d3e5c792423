"""Serial link to the STM32 motor board: protocol, link manager, bridge node and mock board."""
