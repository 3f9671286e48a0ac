"""The folder camera: frames another process writes, matched to the capture by time, placed by
the telemetry and the files' EXIF GPS; a folder that stalls is a skipped frame, not a hang."""

import asyncio
import time

import numpy as np
import pytest
from image_files import write_png

from agent.autopilot.inprocess import InProcessAutopilot
from agent.camera.exif import read_image_file, xmp_fix
from agent.camera.folder import FolderCamera
from agent.camera.frame import FrameError, footprint_side_m
from agent.camera.georef import TiltedFrame
from agent.camera.placing import FramePlacer
from agent.geo import GeoFrame
from sim.vehicle import KinematicVehicle

GEO = GeoFrame(52.0, 5.6, 10.0, 0.0)


async def _airborne(start=(12.0, 8.0), alt_m=7.0) -> InProcessAutopilot:
    autopilot = InProcessAutopilot(KinematicVehicle(start_xy_m=start, speed_m_s=2.0, climb_m_s=1.0))
    await autopilot.connect()
    await autopilot.takeoff(alt_m)
    return autopilot


def _image(seed: int, side: int = 64) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(side, side, 3), dtype=np.uint8)


def test_exif_gps_and_time_read_back(tmp_path):
    now = time.time()
    path = write_png(tmp_path / "a.png", _image(0), lat_deg=-35.3632621, lon_deg=149.1652374, exposure_wall_s=now)
    f = read_image_file(path)
    assert (f.image == _image(0)).all()
    assert f.lat_deg == pytest.approx(-35.3632621, abs=1e-8) and f.lon_deg == pytest.approx(149.1652374, abs=1e-8)
    assert f.exposure_wall_s == pytest.approx(now, abs=1e-5)
    bare = read_image_file(write_png(tmp_path / "b.png", _image(1)))
    assert bare.lat_deg is None and bare.exposure_wall_s is None
    (tmp_path / "c.png").write_bytes(b"not an image")
    with pytest.raises(FrameError, match="cannot read the image"):
        read_image_file(tmp_path / "c.png")


def test_an_xmp_fix_is_read_when_exif_has_none(tmp_path):
    from PIL import Image

    dji = (
        '<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">'
        '<rdf:Description xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/" drone-dji:GpsLatitude="+47.450210"'
        ' drone-dji:GpsLongtitude="+8.682431" drone-dji:RelativeAltitude="+7.00"/></rdf:RDF></x:xmpmeta>'
    )
    Image.fromarray(_image(2)).save(tmp_path / "DJI_0001.JPG", xmp=dji.encode())
    f = read_image_file(tmp_path / "DJI_0001.JPG")
    assert (f.lat_deg, f.lon_deg) == pytest.approx((47.450210, 8.682431))
    assert xmp_fix('<r exif:GPSLatitude="47,27.0126N" exif:GPSLongitude="8,40.9459W"/>') == pytest.approx(
        (47.45021, -8.6824317), abs=1e-6
    )
    assert xmp_fix('<r drone-dji:GpsLatitude="123.0" drone-dji:GpsLongitude="8.0"/>') is None
    assert xmp_fix("<r/>") is None


def _dji_xmp(roll: float, pitch: float, yaw: float) -> bytes:
    return (
        '<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">'
        f'<rdf:Description xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/" drone-dji:FlightRollDegree="{roll:+.2f}"'
        f' drone-dji:FlightPitchDegree="{pitch:+.2f}" drone-dji:FlightYawDegree="{yaw:+.2f}"/></rdf:RDF></x:xmpmeta>'
    ).encode()


def test_an_xmp_attitude_turns_the_footprint_and_a_tilted_frame_is_skipped(tmp_path):
    from PIL import Image

    geo = GeoFrame(52.0, 5.6, 10.0, heading_deg=30.0)  # the field's +y points 30° east of north

    async def main():
        autopilot = await _airborne()
        camera = FolderCamera(tmp_path, FramePlacer(autopilot, fov_deg=33.0, geo=lambda: geo), timeout_s=2.0)

        async def write(name: str, xmp: bytes) -> None:
            await asyncio.sleep(0.05)
            Image.fromarray(_image(3)).save(tmp_path / name, format="JPEG", xmp=xmp)

        task = asyncio.create_task(write("DJI_0001.JPG", _dji_xmp(0.5, -1.0, 120.0)))
        level = await camera.capture()
        await task
        task = asyncio.create_task(write("DJI_0002.JPG", _dji_xmp(18.0, 2.0, 120.0)))
        with pytest.raises(TiltedFrame, match="tilted 18.1° at exposure, beyond camera.max_tilt_deg 15°"):
            await camera.capture()
        await task
        return level

    level = asyncio.run(main())
    # nose at compass 120°, the field's +y at 30°: the image's top edge lies along field +x
    c = np.asarray(level.footprint.corners_m)
    top_mid = (c[0] + c[1]) / 2 - np.asarray(level.footprint.center_m)
    assert np.degrees(np.arctan2(top_mid[0], top_mid[1])) == pytest.approx(90.0, abs=1.5)


def test_a_frame_written_after_the_capture_with_gps_is_placed_by_its_fix(tmp_path):
    async def main():
        autopilot = await _airborne()
        camera = FolderCamera(tmp_path, FramePlacer(autopilot, fov_deg=33.0, geo=lambda: GEO), timeout_s=3.0)
        write_png(tmp_path / "old.png", _image(9))  # from before the capture: never its frame
        old = tmp_path / "old.png"
        past = time.time() - 30.0
        import os

        os.utime(old, (past, past))
        lat, lon = GEO.field_to_wgs84(12.5, 8.25)  # the camera's own fix, half a metre off the telemetry

        async def writer():
            await asyncio.sleep(0.15)  # the camera's latency
            write_png(tmp_path / "IMG_0001.png", _image(1), lat_deg=float(lat), lon_deg=float(lon))

        task = asyncio.create_task(writer())
        frame = await camera.capture()
        await task
        return frame, camera

    frame, camera = asyncio.run(main())
    assert (frame.image == _image(1)).all()
    assert frame.footprint.center_m == pytest.approx((12.5, 8.25), abs=0.005)
    assert frame.footprint.side_m == pytest.approx(footprint_side_m(7.0, 33.0))
    assert frame.footprint.alt_m == pytest.approx(7.0) and camera.frames_captured == 1


def test_without_gps_the_telemetry_places_the_frame_and_each_file_is_used_once(tmp_path):
    async def main():
        autopilot = await _airborne(start=(3.0, 4.0))
        camera = FolderCamera(tmp_path, FramePlacer(autopilot, fov_deg=40.0), timeout_s=2.0)
        frames = []
        for i in range(3):

            async def writer(i=i):
                await asyncio.sleep(0.05)
                write_png(tmp_path / f"{i:04d}.png", _image(i, side=48))

            task = asyncio.create_task(writer())
            frames.append(await camera.capture())
            await task
        return frames

    frames = asyncio.run(main())
    for i, f in enumerate(frames):
        assert (f.image == _image(i, side=48)).all()
        assert f.footprint.center_m == pytest.approx((3.0, 4.0))
        assert f.footprint.side_m == pytest.approx(footprint_side_m(7.0, 40.0))


def test_a_stalled_folder_is_a_frame_error_within_the_timeout(tmp_path):
    async def main():
        autopilot = await _airborne()
        camera = FolderCamera(tmp_path, FramePlacer(autopilot, fov_deg=33.0), timeout_s=0.3)
        with pytest.raises(FrameError, match=r"no new image in .* within 0.3 s of the capture: the camera is missing"):
            await camera.capture()
        assert camera.gaps == 1
        missing = FolderCamera(tmp_path / "nope", FramePlacer(autopilot, fov_deg=33.0), timeout_s=0.3)
        with pytest.raises(FrameError, match="does not exist"):
            await missing.capture()

    asyncio.run(main())


def test_a_file_still_being_written_is_read_once_complete(tmp_path):
    async def main():
        autopilot = await _airborne()
        camera = FolderCamera(tmp_path, FramePlacer(autopilot, fov_deg=33.0), timeout_s=3.0, poll_s=0.02)
        whole = tmp_path / "src.bin"
        write_png(whole, _image(4))
        data = whole.read_bytes()
        whole.unlink()

        async def slow_writer():
            await asyncio.sleep(0.05)
            with open(tmp_path / "slow.png", "wb") as f:
                f.write(data[: len(data) // 2])
                f.flush()
                await asyncio.sleep(0.2)  # several polls see it growing
                f.write(data[len(data) // 2 :])

        task = asyncio.create_task(slow_writer())
        frame = await camera.capture()
        await task
        return frame

    assert (asyncio.run(main()).image == _image(4)).all()


def _huge_png(path, side_px: int = 20_000):
    """A real PNG of ``side_px`` squared black 1-bit pixels: a few tens of kB on disk, 400 Mpx decoded."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    row = b"\x00" + b"\x00" * ((side_px + 7) // 8)
    compressor = zlib.compressobj(9)
    data = b"".join(compressor.compress(row) for _ in range(side_px)) + compressor.flush()
    header = struct.pack(">IIBBBBB", side_px, side_px, 1, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", data) + chunk(b"IEND", b""))
    return path


def test_a_decompression_bomb_is_refused_unread_and_leaves_a_gap_not_a_crash(tmp_path):
    from agent.camera.exif import ImageTooLargeError

    bomb = _huge_png(tmp_path / "IMG_0000.png")
    assert bomb.stat().st_size < 200_000
    with pytest.raises(ImageTooLargeError, match="IMG_0000.png is too large.*400000000 pixels"):
        read_image_file(bomb)
    bomb.unlink()
    from PIL import Image

    big = _huge_png(tmp_path / "big.png", side_px=10_500)  # under PIL's own limit, over a camera's
    with pytest.warns(Image.DecompressionBombWarning), pytest.raises(ImageTooLargeError, match="10500 x 10500 px"):
        read_image_file(big)
    big.unlink()

    async def main():
        autopilot = await _airborne()
        camera = FolderCamera(tmp_path, FramePlacer(autopilot, fov_deg=33.0, geo=lambda: GEO), timeout_s=2.0)

        async def writer(name: str, bombed: bool) -> None:
            await asyncio.sleep(0.1)
            if bombed:
                _huge_png(tmp_path / name)
            else:
                write_png(tmp_path / name, _image(3))

        task = asyncio.create_task(writer("IMG_0001.png", bombed=True))
        with pytest.raises(FrameError, match="too large") as gap:
            await camera.capture()
        await task
        task = asyncio.create_task(writer("IMG_0002.png", bombed=False))
        frame = await camera.capture()  # the next image is a frame again: the bomb is not looked at twice
        await task
        return gap.value, frame, camera

    gap, frame, camera = asyncio.run(main())
    assert "IMG_0001.png" in str(gap) and "left out" in str(gap)
    assert (frame.image == _image(3)).all() and camera.frames_captured == 1 and camera.gaps == 1
