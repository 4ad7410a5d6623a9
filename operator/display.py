"""The operator's pygame window: the latest camera frame and a HUD.

HUD: actual speed (telemetry), commanded speed (the trajectory reference and
the leader's decoded v_l), link state, measured delay both ways, camera frame
age (capture to display), vehicle mode, input-device state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Hud:
    v_kmh: float | None = None
    v_ref_kmh: float | None = None
    v_l_kmh: float = 0.0
    link: str = "waiting"
    delay_fwd_ms: float | None = None
    delay_back_ms: float | None = None
    frame_age_ms: float | None = None
    mode: str = "?"
    device: str = ""
    ready: bool = False
    e_lat_m: float | None = None
    v_limit_kmh: float | None = None
    rtt_ms: float | None = None
    device_lost: bool = False
    notice: str = ""


def _fmt(x: float | None, unit: str, digits: int = 0) -> str:
    return "--" if x is None else f"{x:.{digits}f} {unit}"


class Display:
    """A pygame window of ``width`` x ``height``. `pump` handles events and
    returns False when the window was closed; `show` draws a frame and the HUD."""

    def __init__(self, width: int, height: int, title: str = "wavedrive") -> None:
        import pygame

        pygame.display.init()
        pygame.font.init()
        self.pg = pygame
        self.screen = pygame.display.set_mode((width, height))
        pygame.display.set_caption(title)
        self.font = pygame.font.Font(None, 26)
        self.big = pygame.font.Font(None, 44)
        self.size = (width, height)
        self._frame_surface = None
        self.flips = 0

    def pump(self) -> bool:
        pg = self.pg
        alive = True
        for ev in pg.event.get():
            if ev.type == pg.QUIT or (ev.type == pg.KEYDOWN and ev.key == pg.K_ESCAPE):
                alive = False
        return alive

    def set_frame(self, bgr: np.ndarray) -> None:
        pg = self.pg
        rgb = np.ascontiguousarray(bgr[:, :, ::-1])
        surf = pg.image.frombuffer(rgb.tobytes(), (rgb.shape[1], rgb.shape[0]), "RGB")
        if surf.get_size() != self.size:
            surf = pg.transform.scale(surf, self.size)
        self._frame_surface = surf

    def show(self, hud: Hud) -> None:
        pg = self.pg
        scr = self.screen
        if self._frame_surface is not None:
            scr.blit(self._frame_surface, (0, 0))
        else:
            scr.fill((20, 20, 20))
            msg = self.big.render("waiting for camera...", True, (200, 200, 200))
            scr.blit(msg, (20, self.size[1] // 2))
        panel = pg.Surface((self.size[0], 64), pg.SRCALPHA)
        panel.fill((0, 0, 0, 150))
        scr.blit(panel, (0, 0))
        link_colour = {"up": (80, 230, 80), "late": (240, 200, 40)}.get(hud.link, (240, 60, 60))
        items = [
            (f"{_fmt(hud.v_kmh, 'km/h')}", (255, 255, 255), self.big),
            (f"cmd {_fmt(hud.v_ref_kmh, 'km/h')}  v_l {hud.v_l_kmh:.0f}", (200, 200, 255), self.font),
            (f"link {hud.link}", link_colour, self.font),
            (f"fwd {_fmt(hud.delay_fwd_ms, 'ms')} back {_fmt(hud.delay_back_ms, 'ms')}", (230, 230, 230), self.font),
            (f"frame {_fmt(hud.frame_age_ms, 'ms')}", (230, 230, 230), self.font),
            (hud.mode, (80, 230, 80) if hud.mode == "ARMED" else (240, 60, 60), self.big),
        ]
        x = 10
        for text, colour, font in items:
            s = font.render(text, True, colour)
            scr.blit(s, (x, 8 if font is self.big else 20))
            x += s.get_width() + 24
        # Safety state, large and in the middle: anything but ARMED over a live link is news.
        banner = None
        if hud.device_lost:
            banner = ("INPUT DEVICE LOST - no commands sent", (255, 40, 40))
        elif hud.mode != "ARMED":
            banner = (f"{hud.mode}" + (f" - {hud.notice}" if hud.notice else ""), (255, 60, 60))
        elif hud.link != "up":
            banner = (f"LINK {hud.link.upper()}", link_colour)
        if banner is not None:
            s = self.big.render(banner[0], True, banner[1])
            box = pg.Surface((s.get_width() + 24, s.get_height() + 16), pg.SRCALPHA)
            box.fill((0, 0, 0, 190))
            x0 = (self.size[0] - box.get_width()) // 2
            y0 = self.size[1] // 2 - box.get_height()
            scr.blit(box, (x0, y0))
            scr.blit(s, (x0 + 12, y0 + 8))
        if hud.v_limit_kmh is not None or hud.rtt_ms is not None:
            lim = self.font.render(f"limit {_fmt(hud.v_limit_kmh, 'km/h')}  rtt {_fmt(hud.rtt_ms, 'ms')}", True, (240, 220, 120))
            scr.blit(lim, (self.size[0] - lim.get_width() - 10, 44))
        if not hud.ready:
            warn = self.big.render("release both pedals to start", True, (255, 80, 80))
            scr.blit(warn, (20, self.size[1] - 60))
        dev = self.font.render(hud.device, True, (200, 200, 200))
        scr.blit(dev, (10, 44))
        pg.display.flip()
        self.flips += 1

    def close(self) -> None:
        self.pg.display.quit()
