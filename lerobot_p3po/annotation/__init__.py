"""The one-frame annotation (paper §IV-A): `format` is the saved file (points, labels, the reference
frame as a PNG beside the JSON); `page` is `lerobot-p3po annotate`, the click UI served to a browser
(web/), with non-interactive `--points` / `--from_landmarks`."""

from lerobot_p3po.annotation.format import ANNOTATION_VERSION, Annotation, AnnotationError

__all__ = ["ANNOTATION_VERSION", "Annotation", "AnnotationError"]
