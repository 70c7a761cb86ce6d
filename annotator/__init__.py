"""Exchange with annotation tools (CVAT, COCO, Label Studio)."""
