"""The real finger rig over a serial link: the wire protocol, the link, the rig, its calibrations."""
