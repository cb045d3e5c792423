"""Serial link to the STM32 motor board: protocol, link manager, bridge node and mock board."""
from wmr_common.stop_signals import stop_requests_from_start

stop_requests_from_start()   # a node executable takes SIGINT/SIGTERM/SIGHUP as a stop from here on
