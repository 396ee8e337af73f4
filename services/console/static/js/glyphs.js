// Class glyphs: each class has its own shape (and a text label beside it), so class is never colour alone.

// Okabe-Ito colours (colour-blind safe); the shape says the class on its own.
export const CLASS_COLOURS = {
  quadrotor: "#E69F00", helicopter: "#56B4E9", bird: "#009E73", airplane: "#CC79A7", unknown: "#BBBBBB",
};
export const CLASS_SHORT = { quadrotor: "QUAD", helicopter: "HELI", bird: "BIRD", airplane: "PLANE", unknown: "UNK" };
export const SEVERITY_COLOURS = { info: "#56B4E9", warning: "#E69F00", critical: "#FF4D4D" };

// draw the glyph of `label` centred at (x, y), `r` pixels in radius
export function drawGlyph(ctx, label, x, y, r) {
  ctx.beginPath();
  switch (label) {
    case "quadrotor":  // an X with four rotor discs
      for (const [dx, dy] of [[-1, -1], [1, -1], [1, 1], [-1, 1]]) {
        ctx.moveTo(x, y); ctx.lineTo(x + dx * r * 0.7, y + dy * r * 0.7);
      }
      ctx.stroke();
      for (const [dx, dy] of [[-1, -1], [1, -1], [1, 1], [-1, 1]]) {
        ctx.beginPath(); ctx.arc(x + dx * r * 0.7, y + dy * r * 0.7, r * 0.32, 0, 2 * Math.PI); ctx.stroke();
      }
      return;
    case "helicopter":  // a disc (rotor) crossed by a tail boom
      ctx.arc(x, y, r * 0.85, 0, 2 * Math.PI);
      ctx.moveTo(x - r, y); ctx.lineTo(x + r * 1.3, y);
      ctx.moveTo(x + r * 1.3, y - r * 0.4); ctx.lineTo(x + r * 1.3, y + r * 0.4);
      ctx.stroke();
      return;
    case "bird":  // a chevron of wings
      ctx.moveTo(x - r, y - r * 0.3); ctx.quadraticCurveTo(x - r * 0.4, y - r * 0.7, x, y + r * 0.2);
      ctx.quadraticCurveTo(x + r * 0.4, y - r * 0.7, x + r, y - r * 0.3);
      ctx.stroke();
      return;
    case "airplane":  // a filled triangle with wings
      ctx.moveTo(x, y - r); ctx.lineTo(x + r * 0.25, y + r * 0.8); ctx.lineTo(x - r * 0.25, y + r * 0.8);
      ctx.closePath(); ctx.fill();
      ctx.beginPath(); ctx.moveTo(x - r, y + r * 0.1); ctx.lineTo(x + r, y + r * 0.1); ctx.stroke();
      return;
    default:  // unknown: a dashed square
      ctx.setLineDash([3, 2]); ctx.rect(x - r * 0.75, y - r * 0.75, r * 1.5, r * 1.5); ctx.stroke();
      ctx.setLineDash([]);
  }
}

// a small canvas with the glyph, for the legend and the panels
export function glyphIcon(label, sizePx = 18) {
  const c = document.createElement("canvas");
  c.width = c.height = sizePx;
  const ctx = c.getContext("2d");
  ctx.strokeStyle = ctx.fillStyle = CLASS_COLOURS[label] || CLASS_COLOURS.unknown;
  ctx.lineWidth = 1.6;
  drawGlyph(ctx, label, sizePx / 2, sizePx / 2, sizePx * 0.38);
  return c;
}
