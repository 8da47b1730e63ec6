"""Regenerates `oft_tf_reference.npz`: OFT's TensorFlow image steps applied to LIBERO frames (and one synthetic frame).

Two steps, in two environments (TensorFlow and LIBERO do not share one here):

    python tests/data/make_oft_tf_reference.py frames /tmp/oft_frames.npz           # the harness venv (LIBERO)
    python tests/data/make_oft_tf_reference.py tensorflow /tmp/oft_frames.npz tests/data/oft_tf_reference.npz
                                                                                     # a venv with tensorflow-cpu

The TensorFlow part is written as OFT's `resize_image_for_policy` and `center_crop_image`/`crop_and_resize`
(experiments/robot/openvla_utils.py) compute it; `tests/test_backbone_oft.py` compares our NumPy/Pillow path to it.
"""

import sys

import numpy as np


def frames(out: str) -> None:
    from harness.interfaces.backbone import DUMMY_ACTION
    from harness.infra.gl import ensure_gl
    from harness.interfaces.registry import build_registry

    ensure_gl()
    suite = build_registry().get("suite", "spatial").cls()
    env = suite.make_env(0)
    cams = ("agentview", "robot0_eye_in_hand")
    env.prepare(cameras=cams, every_step=False)
    env.reset(suite.init_states(0)[0])
    for i in range(10):
        env.step(DUMMY_ACTION, frames=cams if i == 9 else ())
    obs = env.observation(0, cams, False)
    yy, xx = np.mgrid[0:256, 0:256]
    # Hard edges and gradients: the worst case for JPEG blocks and Lanczos ringing.
    synthetic = np.stack([(xx % 32 < 16) * 255, yy, ((xx + yy) * 2) % 256], axis=-1).astype(np.uint8)
    np.savez_compressed(out, frames=np.stack([obs.images[c] for c in cams] + [synthetic]))
    env.close()


def tensorflow(inp: str, out: str) -> None:
    import tensorflow as tf
    from PIL import Image

    def resize(img):
        enc = tf.image.encode_jpeg(img)
        dec = tf.io.decode_image(enc, expand_animations=False, dtype=tf.uint8)
        res = tf.image.resize(dec, (224, 224), method="lanczos3", antialias=True)
        return dec.numpy(), tf.cast(tf.clip_by_value(tf.round(res), 0, 255), tf.uint8).numpy()

    def lanczos(img):
        res = tf.image.resize(tf.convert_to_tensor(img), (224, 224), method="lanczos3", antialias=True)
        return tf.cast(tf.clip_by_value(tf.round(res), 0, 255), tf.uint8).numpy()

    def crop(img, crop_scale=0.9):
        image = tf.image.convert_image_dtype(tf.convert_to_tensor(img), tf.float32)[None]
        side = tf.reshape(tf.clip_by_value(tf.sqrt(crop_scale), 0, 1), shape=(1,))
        off = (1 - side) / 2
        boxes = tf.stack([off, off, off + side, off + side], axis=1)
        image = tf.image.crop_and_resize(image, boxes, tf.range(1), (224, 224))[0]
        image = tf.image.convert_image_dtype(tf.clip_by_value(image, 0, 1), tf.uint8, saturate=True)
        return np.asarray(Image.fromarray(image.numpy()).convert("RGB"))

    src = np.load(inp)["frames"]
    jpeg, resized = zip(*(resize(f) for f in src))
    np.savez_compressed(
        out, frames=src, jpeg=np.stack(jpeg), resized=np.stack(resized), lanczos=np.stack([lanczos(f) for f in src]),
        cropped=np.stack([crop(r) for r in resized]), tensorflow=np.array(tf.__version__),
    )


if __name__ == "__main__":
    {"frames": frames, "tensorflow": tensorflow}[sys.argv[1]](*sys.argv[2:])
