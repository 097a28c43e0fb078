//! The simulated endoscope: a fixed virtual pinhole camera looking down at the bench-top workspace, and a
//! renderer that draws each frame from the simulator's own motion at that frame's time. Pure numerics: a scene
//! in, RGB pixels and JPEG bytes out (no UI).
//!
//! # The camera
//!
//! A pinhole camera without lens distortion ([`Camera::endoscope`]), in the patient-side frame of the tasks
//! (metres, pad surface at z = 0, x to the right hand, y away from the operator):
//!
//! - optical centre at (0, −0.09, 0.13) m: 9 cm in front of the pad centre (towards the operator), 13 cm
//!   above it, like a 0° endoscope looking down at the field at about 37° from the vertical;
//! - looking at (0, 0.004, 0.005) m; image x to world +x (PSM1, the right hand, on the right of the picture),
//!   image y down (the near side of the pad at the bottom);
//! - [`WIDTH`] × [`HEIGHT`] pixels, 56° horizontal field of view (fx = fy ≈ 150 px), principal point at the
//!   image centre; pixel (i, j) covers [i, i + 1) × [j, j + 1), so a point projects to pixel
//!   (⌊u⌋, ⌊v⌋).
//!
//! [`Camera::project`] is the model: the tests project the recorded PSM positions with it and look at the pixel.
//!
//! # What a frame shows
//!
//! - the pad (a pink silicone pad on a green drape), lit by the endoscope's own light (brighter near the
//!   camera, a vignette to the edges), with the task's marks: the incision (suturing, reconstructive suturing)
//!   or the four rings on their posts (needle passing);
//! - each tool, from the sample of its recorded `measured_cp` (and `jaw/measured_js`) nearest the frame's
//!   time: its shaft, a dark capsule 8 mm thick from the tool tip to the tool's port (the remote centre of
//!   motion, [`PORTS`]); the two jaws, 10 mm long and near black, from the tip along the shaft's direction,
//!   opened by the recorded jaw angle in the plane facing the camera (the planned jaw where the session has no
//!   jaw stream: reconstructive suturing); and a dot on the tip itself: yellow for PSM1, cyan for PSM2
//!   ([`PSM1_TIP`], [`PSM2_TIP`]);
//! - the needle, an arc (half a circle of the task's needle radius), attached to the tool that holds it (the
//!   simulator knows who holds it: the jaw holds of the plan) in the plane across that tool's shaft and turned
//!   with its wrist, or lying on the pad where the task put it (or where it fell); knot tying shows the suture
//!   instead, from its anchor to the tools holding it;
//! - the caption `SIMULATED` in white on black in the top-left corner (a built-in 5×7 bitmap font), so that no
//!   frame can be mistaken for real footage.
//!
//! Not drawn: the suture of suturing, needle passing and reconstructive suturing, shadows, tissue deformation,
//! and occlusion by the tissue (a needle in the pad is drawn whole, over it).
//!
//! The drawing primitives are written here (filled discs and capsules, no anti-aliasing; no `imageproc`): the
//! frames are small and JPEG-compressed, and every pixel is a deterministic function of the scene, so the same
//! seed gives the same bytes.

use super::motion::ToolMotion;
use super::plan::{NEEDLE_WIDTH, SUTURE_WIDTH};
use crate::session::Stream;
use crate::session::images::{
    FrameLoc, FrameRef, ImageKind, ImageSource, ImageStream, MessageEncoding,
};
use image::{Rgb, RgbImage};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use rayon::prelude::*;
use std::f64::consts::PI;
use std::sync::Arc;

/// The topic of the simulated camera (the left eye of a stereo endoscope, as a ROS 2 image transport names it).
pub const TOPIC: &str = "/endoscope/left/image_raw/compressed";
/// The message type of its frames.
pub const SCHEMA: &str = "sensor_msgs/msg/CompressedImage";
/// `header.frame_id` of every frame.
pub const FRAME_ID: &str = "endoscope_left_optical";
/// Frame rate (Hz): frames at every 100 ms of the session clock, from its first sample to its last.
pub const RATE_HZ: f64 = 10.0;
/// Time between frames (ns).
pub const PERIOD_NS: i64 = 100_000_000;
/// Frame size (pixels).
pub const WIDTH: u32 = 160;
pub const HEIGHT: u32 = 120;
/// JPEG quality (1–100) of every frame.
pub const JPEG_QUALITY: u8 = 50;

/// Colours of what is drawn (before JPEG compression).
pub const PSM1_TIP: [u8; 3] = [255, 214, 0];
pub const PSM2_TIP: [u8; 3] = [0, 200, 255];
pub const SHAFT: [u8; 3] = [62, 64, 72];
pub const JAW: [u8; 3] = [28, 28, 34];
pub const NEEDLE: [u8; 3] = [236, 236, 242];
pub const SUTURE: [u8; 3] = [96, 40, 150];
pub const CAPTION: [u8; 3] = [255, 255, 255];
pub const CAPTION_BOX: [u8; 3] = [0, 0, 0];
const PAD: [f64; 3] = [214.0, 132.0, 128.0];
const DRAPE: [f64; 3] = [44.0, 92.0, 76.0];
const INCISION: [u8; 3] = [122, 28, 36];
const RING: [u8; 3] = [150, 152, 160];
const POST: [u8; 3] = [90, 92, 100];

/// The ports the tool shafts pass through (remote centres of motion), PSM1 and PSM2: above and outside the
/// field, so the shafts come in from the top corners.
pub const PORTS: [[f64; 3]; 2] = [[0.13, 0.09, 0.17], [-0.13, 0.09, 0.17]];
/// Tool shaft radius (m): 8 mm instruments.
const SHAFT_RADIUS: f64 = 0.004;
/// Jaw length and half-thickness (m).
const JAW_LENGTH: f64 = 0.010;
const JAW_RADIUS: f64 = 0.0008;
/// Radius of the dot on a tool tip (m; at least [`TIP_MIN_PX`] pixels).
const TIP_RADIUS: f64 = 0.0018;
const TIP_MIN_PX: f64 = 2.0;
/// Half-thickness of the needle and the suture (m; at least 0.6 px).
const NEEDLE_RADIUS: f64 = 0.0003;
/// Pad extent (m): x in ±PAD_X, y in ±PAD_Y.
const PAD_X: f64 = 0.075;
const PAD_Y: f64 = 0.055;
/// Points closer than this to the camera plane are not drawn (m).
const NEAR: f64 = 0.01;

/// A pinhole camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Optical centre (m).
    pub eye: Vector3<f64>,
    /// Unit vectors of the image x (right), image y (down) and the optical axis (forward).
    pub right: Vector3<f64>,
    pub down: Vector3<f64>,
    pub forward: Vector3<f64>,
    /// Focal lengths and principal point (pixels).
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl Camera {
    /// A camera at `eye` looking at `target` with world +z up (image y is down), `hfov` the horizontal field
    /// of view (rad), square pixels and the principal point at the image centre.
    pub fn look_at(
        eye: Vector3<f64>,
        target: Vector3<f64>,
        width: u32,
        height: u32,
        hfov: f64,
    ) -> Camera {
        let forward = (target - eye).normalize();
        let right = forward.cross(&Vector3::z()).normalize();
        let down = forward.cross(&right);
        let f = width as f64 / 2.0 / (hfov / 2.0).tan();
        Camera {
            eye,
            right,
            down,
            forward,
            fx: f,
            fy: f,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
            width,
            height,
        }
    }

    /// The simulated endoscope (see the module documentation).
    pub fn endoscope() -> Camera {
        Camera::look_at(
            Vector3::new(0.0, -0.09, 0.13),
            Vector3::new(0.0, 0.004, 0.005),
            WIDTH,
            HEIGHT,
            56f64.to_radians(),
        )
    }

    /// Image coordinates (u right, v down, in pixels) and depth along the optical axis (m) of a point in front
    /// of the camera; `None` behind it or closer than 1 cm.
    pub fn project(&self, p: &Vector3<f64>) -> Option<(f64, f64, f64)> {
        let d = p - self.eye;
        let z = d.dot(&self.forward);
        if z < NEAR {
            return None;
        }
        Some((
            self.cx + self.fx * d.dot(&self.right) / z,
            self.cy + self.fy * d.dot(&self.down) / z,
            z,
        ))
    }

    /// The pixel a point falls in, if it is in the image.
    pub fn pixel(&self, p: &Vector3<f64>) -> Option<(u32, u32)> {
        let (u, v, _) = self.project(p)?;
        (u >= 0.0 && v >= 0.0 && u < self.width as f64 && v < self.height as f64)
            .then_some((u as u32, v as u32))
    }

    /// The direction (not normalised) of the ray through image point (u, v).
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        self.forward
            + self.right * ((u - self.cx) / self.fx)
            + self.down * ((v - self.cy) / self.fy)
    }
}

/// A mark on the pad (or above it) that does not move during a trial.
#[derive(Debug, Clone, PartialEq)]
pub enum Mark {
    /// A cut in the pad from `from` to `to`.
    Incision {
        from: Vector3<f64>,
        to: Vector3<f64>,
    },
    /// A ring the needle passes through, in the x–z plane (the needle passes along +y), on a post from the pad.
    Ring { center: Vector3<f64>, radius: f64 },
}

/// The suture of knot tying: anchored in the pad, its long strand and short tail lying on the pad until a
/// tool picks them up.
#[derive(Debug, Clone, PartialEq)]
pub struct Suture {
    pub anchor: Vector3<f64>,
    pub strand: Vector3<f64>,
    pub tail: Vector3<f64>,
}

/// What the task scripts record for the camera besides the tools' motion. Times are seconds of the plan.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Props {
    pub marks: Vec<Mark>,
    /// The needle's radius (m) and the angle along it from where a tool grasps it to its tip (rad); `None`
    /// when the task has no needle.
    pub needle: Option<(f64, f64)>,
    /// Where the needle lies on the pad while no tool holds it: from time t (s), at a point.
    pub needle_rests: Vec<(f64, Vector3<f64>)>,
    pub suture: Option<Suture>,
    /// Where the long strand lies after it was dropped: from time t (s), at a point.
    pub strand_rests: Vec<(f64, Vector3<f64>)>,
}

/// One tool at a frame's time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolView {
    /// The tool tip (`measured_cp` position), m.
    pub tip: Vector3<f64>,
    /// The tool's orientation (`measured_cp` orientation): turns the needle it holds.
    pub orientation: UnitQuaternion<f64>,
    /// Jaw opening (rad).
    pub jaw: f64,
}

/// Where the needle is in a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NeedleView {
    Hidden,
    /// Held by tool 0 (PSM1) or 1 (PSM2).
    Held(usize),
    /// Lying on the pad, grasp point at this position.
    Lying(Vector3<f64>),
}

/// Everything that moves, at one frame's time.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameScene {
    /// PSM1, PSM2.
    pub tools: [ToolView; 2],
    pub needle: NeedleView,
    /// Suture segments (m).
    pub threads: Vec<(Vector3<f64>, Vector3<f64>)>,
}

/// Draws the frames of one trial: the camera, and the background (pad, light, marks) painted once.
#[derive(Debug, Clone)]
pub struct Renderer {
    pub camera: Camera,
    background: RgbImage,
    /// Needle radius and grasp-to-tip angle.
    needle: (f64, f64),
}

impl Renderer {
    pub fn new(camera: Camera, props: &Props) -> Renderer {
        let mut background = RgbImage::new(camera.width, camera.height);
        paint_pad(&camera, &mut background);
        for m in &props.marks {
            match m {
                Mark::Incision { from, to } => {
                    segment(&camera, &mut background, from, to, 0.0007, 0.8, INCISION);
                }
                Mark::Ring { center, radius } => {
                    let foot = Vector3::new(center.x, center.y, 0.0);
                    let bottom = center - Vector3::new(0.0, 0.0, *radius);
                    segment(&camera, &mut background, &foot, &bottom, 0.0008, 0.7, POST);
                    let pts: Vec<Vector3<f64>> = (0..=32)
                        .map(|k| {
                            let a = k as f64 / 32.0 * 2.0 * PI;
                            center + Vector3::new(radius * a.cos(), 0.0, radius * a.sin())
                        })
                        .collect();
                    polyline(&camera, &mut background, &pts, 0.0006, 0.7, RING);
                }
            }
        }
        Renderer {
            camera,
            background,
            needle: props.needle.unwrap_or((0.012, 2.3)),
        }
    }

    /// The frame of `scene`: background, suture, the farther tool, the nearer tool, the needle, the tip dots
    /// and the caption.
    pub fn render(&self, scene: &FrameScene) -> RgbImage {
        let cam = &self.camera;
        let mut img = self.background.clone();
        for (a, b) in &scene.threads {
            segment(cam, &mut img, a, b, NEEDLE_RADIUS, 0.6, SUTURE);
        }
        if let NeedleView::Lying(at) = scene.needle {
            let pts = self.needle_lying(&at);
            polyline(cam, &mut img, &pts, NEEDLE_RADIUS, 0.6, NEEDLE);
        }
        // Farther tool first, so that the nearer one covers it.
        let depth = |k: usize| cam.project(&scene.tools[k].tip).map_or(f64::MAX, |p| p.2);
        let order = if depth(0) >= depth(1) { [0, 1] } else { [1, 0] };
        for &k in &order {
            let t = &scene.tools[k];
            let port = Vector3::from(PORTS[k]);
            segment(cam, &mut img, &t.tip, &port, SHAFT_RADIUS, 1.0, SHAFT);
            for end in jaw_ends(cam, t, &port) {
                segment(cam, &mut img, &t.tip, &end, JAW_RADIUS, 0.8, JAW);
            }
        }
        if let NeedleView::Held(k) = scene.needle
            && let Some(t) = scene.tools.get(k)
        {
            let pts = self.needle_held(t, &Vector3::from(PORTS[k]));
            polyline(cam, &mut img, &pts, NEEDLE_RADIUS, 0.6, NEEDLE);
        }
        for &k in &order {
            let colour = if k == 0 { PSM1_TIP } else { PSM2_TIP };
            if let Some((u, v, z)) = cam.project(&scene.tools[k].tip) {
                disc(
                    &mut img,
                    u,
                    v,
                    (TIP_RADIUS * cam.fx / z).max(TIP_MIN_PX),
                    colour,
                );
            }
        }
        caption(&mut img);
        img
    }

    /// The needle held at its grasp point by tool `t`: a half circle in the plane across the shaft, its
    /// tangent at the grasp point along the tool's x axis (so it turns with the wrist).
    fn needle_held(&self, t: &ToolView, port: &Vector3<f64>) -> Vec<Vector3<f64>> {
        let (r, grasp) = self.needle;
        let u = (port - t.tip).try_normalize(1e-9).unwrap_or(Vector3::z());
        let x = t.orientation * Vector3::x();
        let tangent = (x - u * x.dot(&u))
            .try_normalize(1e-6)
            .unwrap_or_else(|| u.cross(&Vector3::y()).normalize());
        let inward = u.cross(&tangent);
        arc_points(&t.tip, &tangent, &inward, r, grasp)
    }

    /// The needle lying flat on the pad with its grasp point at `at`.
    fn needle_lying(&self, at: &Vector3<f64>) -> Vec<Vector3<f64>> {
        let (r, grasp) = self.needle;
        let at = Vector3::new(at.x, at.y, at.z.max(0.0005));
        arc_points(&at, &Vector3::x(), &Vector3::y(), r, grasp)
    }
}

/// Points of a needle of radius `r` through `grasp_point` with the given unit tangent there and the unit
/// direction to the circle's centre: from its tail (π − `grasp` behind the grasp point) to its tip (`grasp`
/// ahead), half a circle in all.
fn arc_points(
    grasp_point: &Vector3<f64>,
    tangent: &Vector3<f64>,
    inward: &Vector3<f64>,
    r: f64,
    grasp: f64,
) -> Vec<Vector3<f64>> {
    let c = grasp_point + inward * r;
    (0..=24)
        .map(|k| {
            let phi = -(PI - grasp) + PI * k as f64 / 24.0;
            c + (-inward * phi.cos() + tangent * phi.sin()) * r
        })
        .collect()
}

/// The ends of a tool's two jaws: from the tip along the shaft's direction (away from the port), each at half
/// the jaw angle from the axis, opening in the plane that faces the camera.
pub fn jaw_ends(cam: &Camera, t: &ToolView, port: &Vector3<f64>) -> [Vector3<f64>; 2] {
    let axis = (t.tip - port).try_normalize(1e-9).unwrap_or(-Vector3::z());
    let view = t.tip - cam.eye;
    let side = axis.cross(&view).try_normalize(1e-9).unwrap_or(cam.right);
    let half = 0.5 * t.jaw.max(0.0);
    let along = axis * (JAW_LENGTH * half.cos());
    let across = side * (JAW_LENGTH * half.sin());
    [t.tip + along + across, t.tip + along - across]
}

/// The pad and drape under the endoscope's light: each pixel's ray meets the plane z = 0; brightness falls
/// with the squared distance from the light (at the camera) and with the angle of incidence, and a vignette
/// darkens the corners.
fn paint_pad(cam: &Camera, img: &mut RgbImage) {
    let (w, h) = (cam.width as f64, cam.height as f64);
    // Distance to the pad along the optical axis: the reference brightness.
    let d0 = cam.eye.z / (-cam.forward.z).max(1e-6);
    for y in 0..cam.height {
        for x in 0..cam.width {
            let (u, v) = (x as f64 + 0.5, y as f64 + 0.5);
            let ray = cam.ray(u, v);
            let rgb = if ray.z < -1e-9 {
                let s = -cam.eye.z / ray.z;
                let hit = cam.eye + ray * s;
                let dist = (hit - cam.eye).norm();
                let cos = -ray.z / ray.norm();
                let cos0 = -cam.forward.z;
                let light = ((d0 / dist).powi(2) * cos / cos0).clamp(0.3, 1.15);
                let base = if hit.x.abs() <= PAD_X && hit.y.abs() <= PAD_Y {
                    PAD
                } else {
                    DRAPE
                };
                [base[0] * light, base[1] * light, base[2] * light]
            } else {
                DRAPE.map(|c| c * 0.3)
            };
            let rx = (u - w / 2.0) / (w / 2.0);
            let ry = (v - h / 2.0) / (w / 2.0);
            let vignette = (1.0 - 0.35 * (rx * rx + ry * ry)).max(0.2);
            img.put_pixel(
                x,
                y,
                Rgb(rgb.map(|c| (c * vignette).round().clamp(0.0, 255.0) as u8)),
            );
        }
    }
}

/// A filled disc centred at (u, v) in image coordinates: every pixel whose centre is within `r` (and at
/// least the pixel (u, v) falls in).
pub fn disc(img: &mut RgbImage, u: f64, v: f64, r: f64, colour: [u8; 3]) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    if !(u.is_finite() && v.is_finite() && r.is_finite()) {
        return;
    }
    let (x0, x1) = ((u - r).floor() as i64, (u + r).ceil() as i64);
    let (y0, y1) = ((v - r).floor() as i64, (v + r).ceil() as i64);
    if x1 < 0 || y1 < 0 || x0 >= w || y0 >= h {
        return;
    }
    for y in y0.max(0)..=y1.min(h - 1) {
        for x in x0.max(0)..=x1.min(w - 1) {
            let (dx, dy) = (x as f64 + 0.5 - u, y as f64 + 0.5 - v);
            if dx * dx + dy * dy <= r * r {
                img.put_pixel(x as u32, y as u32, Rgb(colour));
            }
        }
    }
    let (px, py) = (u.floor() as i64, v.floor() as i64);
    if (0..w).contains(&px) && (0..h).contains(&py) {
        img.put_pixel(px as u32, py as u32, Rgb(colour));
    }
}

/// A 3-D capsule from `a` to `b` of radius `radius` (m), drawn as discs along its projection at most half a
/// pixel apart, each of the radius its depth gives (at least `min_px`). The part closer than 1 cm to the
/// camera plane is cut off; discs far outside the image are skipped.
fn segment(
    cam: &Camera,
    img: &mut RgbImage,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    radius: f64,
    min_px: f64,
    colour: [u8; 3],
) {
    // Clip to the half-space in front of the near plane.
    let za = (a - cam.eye).dot(&cam.forward) - NEAR;
    let zb = (b - cam.eye).dot(&cam.forward) - NEAR;
    if za < 0.0 && zb < 0.0 {
        return;
    }
    let (a, b) = if za < 0.0 {
        (a + (b - a) * (za / (za - zb)), *b)
    } else if zb < 0.0 {
        (*a, a + (b - a) * (za / (za - zb)))
    } else {
        (*a, *b)
    };
    let (Some(pa), Some(pb)) = (cam.project(&a), cam.project(&b)) else {
        return;
    };
    let len_px = ((pb.0 - pa.0).powi(2) + (pb.1 - pa.1).powi(2)).sqrt();
    let n = ((2.0 * len_px).ceil() as usize).clamp(1, 4000);
    let margin = 40.0;
    for k in 0..=n {
        let p = a + (b - a) * (k as f64 / n as f64);
        if let Some((u, v, z)) = cam.project(&p) {
            if u < -margin
                || v < -margin
                || u > cam.width as f64 + margin
                || v > cam.height as f64 + margin
            {
                continue;
            }
            disc(img, u, v, (radius * cam.fx / z).max(min_px), colour);
        }
    }
}

fn polyline(
    cam: &Camera,
    img: &mut RgbImage,
    pts: &[Vector3<f64>],
    radius: f64,
    min_px: f64,
    colour: [u8; 3],
) {
    for w in pts.windows(2) {
        segment(cam, img, &w[0], &w[1], radius, min_px, colour);
    }
}

/// The caption's text.
pub const CAPTION_TEXT: &str = "SIMULATED";
/// Where the caption's first glyph starts (its top-left pixel) and the glyph cell (5×7 plus one column of
/// spacing).
pub const CAPTION_AT: (u32, u32) = (3, 3);
const GLYPH_W: u32 = 5;
const GLYPH_H: u32 = 7;
const ADVANCE: u32 = 6;

/// 5×7 glyphs, one row per byte, the leftmost column in bit 4.
fn glyph(c: char) -> [u8; 7] {
    match c {
        'S' => [
            0b01111, 0b10000, 0b10000, 0b01110, 0b00001, 0b00001, 0b11110,
        ],
        'I' => [
            0b01110, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110,
        ],
        'M' => [
            0b10001, 0b11011, 0b10101, 0b10101, 0b10001, 0b10001, 0b10001,
        ],
        'U' => [
            0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110,
        ],
        'L' => [
            0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b11111,
        ],
        'A' => [
            0b01110, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001,
        ],
        'T' => [
            0b11111, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100,
        ],
        'E' => [
            0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b11111,
        ],
        'D' => [
            0b11110, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b11110,
        ],
        _ => [0; 7],
    }
}

/// The pixels of the caption's strokes (image coordinates), in glyph order.
pub fn caption_pixels() -> Vec<(u32, u32)> {
    let mut out = Vec::new();
    for (i, c) in CAPTION_TEXT.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..GLYPH_W {
                if bits & (1 << (GLYPH_W - 1 - col)) != 0 {
                    out.push((
                        CAPTION_AT.0 + i as u32 * ADVANCE + col,
                        CAPTION_AT.1 + row as u32,
                    ));
                }
            }
        }
    }
    out
}

/// The black box behind the caption: (x0, y0, x1, y1), exclusive ends.
pub fn caption_box() -> (u32, u32, u32, u32) {
    let n = CAPTION_TEXT.chars().count() as u32;
    (
        CAPTION_AT.0 - 2,
        CAPTION_AT.1 - 2,
        CAPTION_AT.0 + n * ADVANCE + 1,
        CAPTION_AT.1 + GLYPH_H + 2,
    )
}

fn caption(img: &mut RgbImage) {
    let (x0, y0, x1, y1) = caption_box();
    for y in y0..y1.min(img.height()) {
        for x in x0..x1.min(img.width()) {
            img.put_pixel(x, y, Rgb(CAPTION_BOX));
        }
    }
    for (x, y) in caption_pixels() {
        if x < img.width() && y < img.height() {
            img.put_pixel(x, y, Rgb(CAPTION));
        }
    }
}

/// JPEG bytes of a frame at [`JPEG_QUALITY`] (baseline, the `image` crate's encoder: the same pixels give the
/// same bytes).
pub fn encode_jpeg(img: &RgbImage) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(4096);
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, JPEG_QUALITY)
        .encode_image(img)
        .map_err(|e| e.to_string())?;
    Ok(out)
}

/// The needle at plan time `t` (s): held by the tool whose needle hold covers `t` (the one that took it first
/// while both hold it), else lying where it was last put down, or under the tool that last let it go.
/// `holds` are each tool's jaw holds (start, end, width); `tip_at(k, t)` is tool k's planned tip.
pub fn needle_at(
    t: f64,
    props: &Props,
    holds: [&[(f64, f64, f64)]; 2],
    needle_width: f64,
    tip_at: impl Fn(usize, f64) -> Vector3<f64>,
) -> NeedleView {
    if props.needle.is_none() {
        return NeedleView::Hidden;
    }
    let held = (0..2)
        .filter_map(|k| {
            holds[k]
                .iter()
                .find(|h| h.2 == needle_width && h.0 <= t && t < h.1)
                .map(|h| (h.0, k))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0));
    if let Some((_, k)) = held {
        return NeedleView::Held(k);
    }
    lying(t, &props.needle_rests, holds, needle_width, tip_at)
        .map_or(NeedleView::Hidden, NeedleView::Lying)
}

/// Where something lies at `t`: the latest rest recorded at or before `t`, unless a tool let it go later
/// (then under that tool's tip at the moment it let go).
fn lying(
    t: f64,
    rests: &[(f64, Vector3<f64>)],
    holds: [&[(f64, f64, f64)]; 2],
    width: f64,
    tip_at: impl Fn(usize, f64) -> Vector3<f64>,
) -> Option<Vector3<f64>> {
    let rest = rests
        .iter()
        .filter(|r| r.0 <= t)
        .max_by(|a, b| a.0.total_cmp(&b.0));
    let released = (0..2)
        .flat_map(|k| {
            holds[k]
                .iter()
                .filter(|h| h.2 == width && h.1 <= t)
                .map(move |h| (h.1, k))
        })
        .max_by(|a, b| a.0.total_cmp(&b.0));
    match (rest, released) {
        (Some(r), Some((te, _))) if r.0 >= te => Some(r.1),
        (_, Some((te, k))) => {
            let p = tip_at(k, te);
            Some(Vector3::new(p.x, p.y, 0.0015))
        }
        (Some(r), None) => Some(r.1),
        (None, None) => None,
    }
}

/// The suture at plan time `t`: a thread from the anchor to each tool that holds suture; the long strand lies
/// on the pad while no tool holds it, the short tail while fewer than two do.
pub fn threads_at(
    t: f64,
    props: &Props,
    holds: [&[(f64, f64, f64)]; 2],
    suture_width: f64,
    tips: [Vector3<f64>; 2],
    tip_at: impl Fn(usize, f64) -> Vector3<f64>,
) -> Vec<(Vector3<f64>, Vector3<f64>)> {
    let Some(s) = &props.suture else {
        return Vec::new();
    };
    let holding: Vec<usize> = (0..2)
        .filter(|&k| {
            holds[k]
                .iter()
                .any(|h| h.2 == suture_width && h.0 <= t && t < h.1)
        })
        .collect();
    let mut out: Vec<(Vector3<f64>, Vector3<f64>)> =
        holding.iter().map(|&k| (s.anchor, tips[k])).collect();
    if holding.is_empty() {
        let mut rests = vec![(0.0, s.strand)];
        rests.extend(props.strand_rests.iter().copied());
        let end = lying(t, &rests, holds, suture_width, tip_at).unwrap_or(s.strand);
        out.push((s.anchor, end));
    }
    if holding.len() < 2 {
        out.push((s.anchor, s.tail));
    }
    out
}

/// One tool's recording and plan, what a frame of it is drawn from.
#[derive(Debug, Clone, Copy)]
pub struct ToolInput<'a> {
    /// `measured_cp` (PoseStamped channels): the tip and orientation drawn.
    pub pose: &'a Stream,
    /// `jaw/measured_js` (position[0]): the jaw angle drawn; without it, the planned jaw.
    pub jaw: Option<&'a Stream>,
    /// The planned motion: who holds the needle when, where a tool let it go.
    pub motion: &'a ToolMotion,
}

/// A stream's channel values by name.
fn channel<'a>(s: &'a Stream, name: &str) -> Option<&'a [f64]> {
    s.channels
        .iter()
        .find(|c| c.name == name)
        .map(|c| c.values.as_slice())
}

/// Index of the sample of `ts` nearest to `t` (the later one on a tie); `None` when empty.
fn nearest(ts: &[i64], t: i64) -> Option<usize> {
    let i = ts.partition_point(|&x| x < t);
    match (i.checked_sub(1), ts.get(i)) {
        (Some(a), Some(&b)) => Some(if t - ts[a] < b - t { a } else { i }),
        (Some(a), None) => Some(a),
        (None, Some(_)) => Some(0),
        (None, None) => None,
    }
}

/// What a tool's recording says at `t_ns`: the nearest sample's tip, orientation and jaw angle.
fn tool_view(input: &ToolInput, t_ns: i64, t_s: f64) -> Option<ToolView> {
    let s = input.pose;
    let i = nearest(&s.timestamps, t_ns)?;
    let v = |name: &str| channel(s, name).and_then(|c| c.get(i).copied());
    let tip = Vector3::new(
        v("pose.position.x")?,
        v("pose.position.y")?,
        v("pose.position.z")?,
    );
    let q = Quaternion::new(
        v("pose.orientation.w")?,
        v("pose.orientation.x")?,
        v("pose.orientation.y")?,
        v("pose.orientation.z")?,
    );
    let orientation = if q.norm() > 1e-9 && q.coords.iter().all(|c| c.is_finite()) {
        UnitQuaternion::from_quaternion(q)
    } else {
        UnitQuaternion::identity()
    };
    let jaw = match input.jaw {
        Some(j) => {
            let k = nearest(&j.timestamps, t_ns)?;
            channel(j, "position[0]").and_then(|c| c.get(k).copied())?
        }
        None => input.motion.jaw.eval(t_s).angle,
    };
    Some(ToolView {
        tip,
        orientation,
        jaw,
    })
}

/// The simulated endoscope's image stream of a session: a JPEG frame every [`PERIOD_NS`] from `start_ns`
/// (the plan's time 0, the first sample) to the last pose sample, drawn from the recorded poses and jaws of
/// PSM1 and PSM2 (`tools`) and the task's `props`. A frame that cannot be drawn or encoded is left out with a
/// warning in `warnings`.
pub fn endoscope_stream(
    tools: [ToolInput; 2],
    props: &Props,
    start_ns: i64,
    warnings: &mut Vec<String>,
) -> ImageStream {
    let renderer = Renderer::new(Camera::endoscope(), props);
    let end_ns = tools
        .iter()
        .filter_map(|t| t.pose.timestamps.last().copied())
        .min()
        .unwrap_or(start_ns - 1);
    let n = if end_ns >= start_ns {
        ((end_ns - start_ns) / PERIOD_NS + 1) as usize
    } else {
        0
    };
    let holds = [
        tools[0].motion.jaw.holds.as_slice(),
        tools[1].motion.jaw.holds.as_slice(),
    ];
    let tip_at = |k: usize, t: f64| tools[k].motion.eval(t).0;
    let frames: Vec<Result<FrameRef, String>> = (0..n)
        .into_par_iter()
        .map(|j| {
            let t_ns = start_ns + j as i64 * PERIOD_NS;
            let t_s = j as f64 * PERIOD_NS as f64 * 1e-9;
            let view = |k: usize| {
                tool_view(&tools[k], t_ns, t_s).ok_or_else(|| {
                    format!(
                        "simulated endoscope: no pose of {} at {t_s:.1} s; frame left out",
                        tools[k].pose.topic
                    )
                })
            };
            let views = [view(0)?, view(1)?];
            let scene = FrameScene {
                needle: needle_at(t_s, props, holds, NEEDLE_WIDTH, tip_at),
                threads: threads_at(
                    t_s,
                    props,
                    holds,
                    SUTURE_WIDTH,
                    [views[0].tip, views[1].tip],
                    tip_at,
                ),
                tools: views,
            };
            let jpeg = encode_jpeg(&renderer.render(&scene)).map_err(|e| {
                format!("simulated endoscope: the frame at {t_s:.1} s cannot be encoded: {e}")
            })?;
            let msg = crate::session::mcap::write::compressed_image_message(
                t_ns, FRAME_ID, "jpeg", &jpeg,
            );
            Ok(FrameRef {
                time_ns: t_ns,
                loc: FrameLoc::Inline(Arc::from(msg)),
            })
        })
        .collect();
    let mut out = Vec::with_capacity(n);
    let mut failed: Vec<String> = Vec::new();
    for f in frames {
        match f {
            Ok(f) => out.push(f),
            Err(e) => failed.push(e),
        }
    }
    match failed.len() {
        0 => {}
        1 => warnings.append(&mut failed),
        k => warnings.push(format!("{} (and {} more frames)", failed[0], k - 1)),
    }
    ImageStream {
        name: TOPIC.to_string(),
        schema: SCHEMA.to_string(),
        source: ImageSource::Mcap {
            path: Default::default(),
            kind: ImageKind::RosCompressed,
            encoding: MessageEncoding::Cdr,
        },
        frames: out,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene(jaw: f64) -> FrameScene {
        FrameScene {
            tools: [
                ToolView {
                    tip: Vector3::new(0.02, 0.0, 0.02),
                    orientation: UnitQuaternion::identity(),
                    jaw,
                },
                ToolView {
                    tip: Vector3::new(-0.025, -0.01, 0.015),
                    orientation: UnitQuaternion::identity(),
                    jaw: 0.1,
                },
            ],
            needle: NeedleView::Hidden,
            threads: Vec::new(),
        }
    }

    #[test]
    fn projection_of_known_points() {
        let c = Camera::endoscope();
        // The target is on the optical axis: the image centre.
        let (u, v, z) = c.project(&Vector3::new(0.0, 0.004, 0.005)).unwrap();
        assert!(
            (u - 80.0).abs() < 1e-9 && (v - 60.0).abs() < 1e-9,
            "{u} {v}"
        );
        assert!((z - (0.094f64.powi(2) + 0.125f64.powi(2)).sqrt()).abs() < 1e-12);
        // Right hand on the right, far side of the pad at the top.
        let (u, _, _) = c.project(&Vector3::new(0.03, 0.0, 0.0)).unwrap();
        assert!(u > 100.0, "{u}");
        let (_, v_far, _) = c.project(&Vector3::new(0.0, 0.03, 0.0)).unwrap();
        let (_, v_near, _) = c.project(&Vector3::new(0.0, -0.03, 0.0)).unwrap();
        assert!(v_far < 60.0 && v_near > 60.0, "{v_far} {v_near}");
        // 56° horizontal field of view.
        assert!((c.fx - 80.0 / 28f64.to_radians().tan()).abs() < 1e-9);
        assert_eq!(c.project(&Vector3::new(0.0, -0.2, 0.2)), None);
        assert_eq!(c.pixel(&Vector3::new(0.0, 0.004, 0.005)), Some((80, 60)));
    }

    #[test]
    fn tips_are_drawn_where_they_project() {
        let r = Renderer::new(Camera::endoscope(), &Props::default());
        let s = scene(0.5);
        let img = r.render(&s);
        for (k, colour) in [(0, PSM1_TIP), (1, PSM2_TIP)] {
            let (x, y) = r.camera.pixel(&s.tools[k].tip).unwrap();
            assert_eq!(img.get_pixel(x, y).0, colour, "tool {k} at {x},{y}");
        }
        // Moving the tool moves the dot.
        let mut moved = s.clone();
        moved.tools[0].tip += Vector3::new(-0.01, 0.005, 0.0);
        let img2 = r.render(&moved);
        let (x0, y0) = r.camera.pixel(&s.tools[0].tip).unwrap();
        let (x1, y1) = r.camera.pixel(&moved.tools[0].tip).unwrap();
        assert!(x1 + 5 < x0, "{x0} → {x1}");
        assert_eq!(img2.get_pixel(x1, y1).0, PSM1_TIP);
        assert_ne!(img2.get_pixel(x0, y0).0, PSM1_TIP);
    }

    #[test]
    fn jaws_open_with_the_jaw_angle() {
        let r = Renderer::new(Camera::endoscope(), &Props::default());
        let port = Vector3::from(PORTS[0]);
        let closed = scene(0.0);
        let open = scene(1.0);
        let ends_closed = jaw_ends(&r.camera, &closed.tools[0], &port);
        let ends_open = jaw_ends(&r.camera, &open.tools[0], &port);
        // Closed, both jaws end at the same point; open, 2·L·sin(½ angle) apart.
        assert!((ends_closed[0] - ends_closed[1]).norm() < 1e-12);
        let gap = (ends_open[0] - ends_open[1]).norm();
        assert!(
            (gap - 2.0 * JAW_LENGTH * 0.5f64.sin()).abs() < 1e-12,
            "{gap}"
        );
        let (a, b) = (r.render(&closed), r.render(&open));
        for end in ends_open {
            let (x, y) = r.camera.pixel(&end).unwrap();
            assert_eq!(b.get_pixel(x, y).0, JAW, "open jaw end at {x},{y}");
            assert_ne!(a.get_pixel(x, y).0, JAW, "closed: no jaw at {x},{y}");
        }
        let count = |img: &RgbImage| img.pixels().filter(|p| p.0 == JAW).count();
        assert!(count(&b) > count(&a) + 3, "{} {}", count(&b), count(&a));
    }

    #[test]
    fn caption_and_needle() {
        let props = Props {
            needle: Some((0.012, 2.3)),
            ..Default::default()
        };
        let r = Renderer::new(Camera::endoscope(), &props);
        let mut s = scene(0.3);
        let plain = r.render(&s);
        let px = caption_pixels();
        assert_eq!(px.len(), 135, "strokes of S I M U L A T E D");
        for &(x, y) in &px {
            assert_eq!(plain.get_pixel(x, y).0, CAPTION);
        }
        let (x0, y0, x1, _) = caption_box();
        assert_eq!(plain.get_pixel(x0, y0).0, CAPTION_BOX);
        assert_eq!(plain.get_pixel(x1 - 1, y0).0, CAPTION_BOX);
        // The needle drawn in PSM2's jaws adds needle pixels near PSM2's tip; lying, near its place.
        let needle_px = |img: &RgbImage| img.pixels().filter(|p| p.0 == NEEDLE).count();
        assert_eq!(needle_px(&plain), 0);
        s.needle = NeedleView::Held(1);
        let held = r.render(&s);
        assert!(needle_px(&held) >= 10, "{}", needle_px(&held));
        s.needle = NeedleView::Lying(Vector3::new(0.0, 0.02, 0.0));
        let lying = r.render(&s);
        let (x, y) = r.camera.pixel(&Vector3::new(0.0, 0.02, 0.0005)).unwrap();
        let near = (x.saturating_sub(12)..x + 12)
            .flat_map(|i| (y.saturating_sub(12)..y + 12).map(move |j| (i, j)))
            .filter(|&(i, j)| lying.get_pixel(i, j).0 == NEEDLE)
            .count();
        assert!(near >= 10, "{near}");
    }

    #[test]
    fn needle_holder_and_rests() {
        let props = Props {
            needle: Some((0.012, 2.3)),
            needle_rests: vec![(0.0, Vector3::new(0.01, 0.0, 0.0015))],
            ..Default::default()
        };
        let right = [(1.0, 3.0, 0.08), (5.0, 6.0, 0.02)];
        let left = [(2.5, 4.0, 0.08)];
        let tip = |k: usize, t: f64| Vector3::new(k as f64, t, 9.0);
        let at = |t: f64| needle_at(t, &props, [&right, &left], 0.08, tip);
        assert_eq!(at(0.5), NeedleView::Lying(Vector3::new(0.01, 0.0, 0.0015)));
        assert_eq!(at(1.0), NeedleView::Held(0));
        assert_eq!(at(2.9), NeedleView::Held(0), "the giver while both hold");
        assert_eq!(at(3.5), NeedleView::Held(1));
        // Let go at 4 s by PSM2 and not put anywhere: under PSM2's tip then, on the pad.
        assert_eq!(at(5.5), NeedleView::Lying(Vector3::new(1.0, 4.0, 0.0015)));
        let none = Props::default();
        assert_eq!(
            needle_at(1.5, &none, [&right, &left], 0.08, tip),
            NeedleView::Hidden
        );
    }

    #[test]
    fn same_scene_same_jpeg() {
        let r = Renderer::new(Camera::endoscope(), &Props::default());
        let a = encode_jpeg(&r.render(&scene(0.4))).unwrap();
        let b = encode_jpeg(&r.render(&scene(0.4))).unwrap();
        assert_eq!(a, b);
        assert_eq!(&a[..2], &[0xFF, 0xD8]);
        let back = image::load_from_memory(&a).unwrap();
        assert_eq!((back.width(), back.height()), (WIDTH, HEIGHT));
    }
}
