# Builds the exported governor: libcoopgov.a and the example coopgov_replay.
# Keep the floating-point flags: no -ffast-math, no FMA contraction (-std=c99
# turns it off in GCC; with another compiler add -ffp-contract=off) if the
# results must stay bit-identical to coopctl's Python governor.
CC ?= cc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -O2
OBJ = coopgov.o coopgov_model.o coopgov_table.o

all: libcoopgov.a coopgov_replay

libcoopgov.a: $(OBJ)
	$(AR) rcs $@ $(OBJ)

%.o: %.c coopgov.h
	$(CC) $(CFLAGS) -c $< -o $@

coopgov_replay: main.c libcoopgov.a
	$(CC) $(CFLAGS) -o $@ main.c libcoopgov.a -lm

clean:
	rm -f $(OBJ) libcoopgov.a coopgov_replay

.PHONY: all clean
