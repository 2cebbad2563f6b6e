"""The PIC link: servo units and limits, the sans-IO wire codec, the serial link and the
20 ms servo scheduler (wire protocol: firmware_proto/SPEC.md)."""
