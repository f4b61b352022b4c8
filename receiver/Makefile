# shipatt receiver integration kit (README.md). `make` builds the example receiver,
# `make generate` regenerates generated/ from ../dbc/shipatt_v1.dbc (needs python3 with cantools).
CC ?= cc
CFLAGS ?= -O2
CFLAGS += -std=c99 -Wall -Wextra -Werror
PYTHON ?= python3
SRC = shipatt_rx.c generated/shipatt_v1.c generated/shipatt_v1_protocol.c

all: shipatt_receiver

shipatt_receiver: example_receiver.c $(SRC) shipatt_rx.h generated/shipatt_v1.h generated/shipatt_v1_protocol.h
	$(CC) $(CFLAGS) -o $@ example_receiver.c $(SRC)

generate:
	$(PYTHON) generate.py

clean:
	rm -f shipatt_receiver

.PHONY: all generate clean
