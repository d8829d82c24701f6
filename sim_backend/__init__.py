"""The hardware-in-the-loop mock: simulated controller firmware, the DMA plant, a simulated
PRMS device and the virtual bench that wires them together. It is the other side of the
wire: it imports `dmadrive.model`, `dmadrive.protocol` and `firmware_proto`, never the
driver's I/O layers."""
