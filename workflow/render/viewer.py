"""A self-contained interactive view of a textured mesh for an HTML page (WebGL, no library).

:func:`viewer_html` returns one ``<div>`` with a ``<canvas>`` and a small script: the mesh
(float32 positions and texture coordinates, uint32 indices) and its texture (JPEG) are embedded
as base64, so the page fetches nothing when it is viewed, offline or from a ``file://`` URL.
Drag turns the model (about its vertical, and up/down), the wheel zooms, a double click goes
back to the first view. The texture is shown unlit (the photographs hold the light), as
photogrammetry viewers do.

The positions are given in a frame with y up (the caller turns the model); they are centred and
scaled to a unit radius here.
"""

from __future__ import annotations

import base64
import html
import json

import numpy as np

_SCRIPT = r"""
(function(){
const root=document.getElementById(%(id)s), cv=root.querySelector('canvas');
const msg=root.querySelector('.viewer-msg');
const b64=s=>Uint8Array.from(atob(s),c=>c.charCodeAt(0)).buffer;
const D=%(data)s;
const gl=cv.getContext('webgl',{antialias:true,preserveDrawingBuffer:true});
if(!gl){msg.textContent='this browser has no WebGL: the interactive view is not shown';return;}
if(!gl.getExtension('OES_element_index_uint')){msg.textContent='WebGL without 32-bit indices';return;}
const pos=new Float32Array(b64(D.pos)), uv=new Float32Array(b64(D.uv)), idx=new Uint32Array(b64(D.idx));
function sh(t,s){const o=gl.createShader(t);gl.shaderSource(o,s);gl.compileShader(o);return o;}
const pr=gl.createProgram();
gl.attachShader(pr,sh(gl.VERTEX_SHADER,'attribute vec3 p;attribute vec2 t;uniform mat4 m;varying vec2 v;void main(){v=t;gl_Position=m*vec4(p,1.0);}'));
gl.attachShader(pr,sh(gl.FRAGMENT_SHADER,'precision mediump float;varying vec2 v;uniform sampler2D s;void main(){gl_FragColor=texture2D(s,v);}'));
gl.linkProgram(pr);gl.useProgram(pr);
function buf(a,tgt){const b=gl.createBuffer();gl.bindBuffer(tgt,b);gl.bufferData(tgt,a,gl.STATIC_DRAW);return b;}
function attr(name,a,n){buf(a,gl.ARRAY_BUFFER);const l=gl.getAttribLocation(pr,name);gl.enableVertexAttribArray(l);gl.vertexAttribPointer(l,n,gl.FLOAT,false,0,0);}
attr('p',pos,3);attr('t',uv,2);buf(idx,gl.ELEMENT_ARRAY_BUFFER);
const tex=gl.createTexture();gl.bindTexture(gl.TEXTURE_2D,tex);
gl.texImage2D(gl.TEXTURE_2D,0,gl.RGBA,1,1,0,gl.RGBA,gl.UNSIGNED_BYTE,new Uint8Array([160,160,160,255]));
const img=new Image();
img.onload=function(){gl.bindTexture(gl.TEXTURE_2D,tex);gl.pixelStorei(gl.UNPACK_FLIP_Y_WEBGL,false);
 gl.texImage2D(gl.TEXTURE_2D,0,gl.RGBA,gl.RGBA,gl.UNSIGNED_BYTE,img);
 gl.texParameteri(gl.TEXTURE_2D,gl.TEXTURE_WRAP_S,gl.CLAMP_TO_EDGE);gl.texParameteri(gl.TEXTURE_2D,gl.TEXTURE_WRAP_T,gl.CLAMP_TO_EDGE);
 const pot=(img.width&(img.width-1))==0&&(img.height&(img.height-1))==0;
 if(pot){gl.generateMipmap(gl.TEXTURE_2D);gl.texParameteri(gl.TEXTURE_2D,gl.TEXTURE_MIN_FILTER,gl.LINEAR_MIPMAP_LINEAR);}
 else gl.texParameteri(gl.TEXTURE_2D,gl.TEXTURE_MIN_FILTER,gl.LINEAR);
 gl.texParameteri(gl.TEXTURE_2D,gl.TEXTURE_MAG_FILTER,gl.LINEAR);draw();root.dataset.ready='1';};
img.src='data:image/jpeg;base64,'+D.tex;
gl.enable(gl.DEPTH_TEST);
const v0={yaw:D.yaw,pitch:D.pitch,dist:3.2};let st=Object.assign({},v0);
function mul(a,b){const o=new Float32Array(16);for(let i=0;i<4;i++)for(let j=0;j<4;j++){let s=0;for(let k=0;k<4;k++)s+=a[k*4+j]*b[i*4+k];o[i*4+j]=s;}return o;}
function draw(){const w=cv.clientWidth,h=cv.clientHeight,dpr=window.devicePixelRatio||1;
 if(cv.width!=Math.round(w*dpr)||cv.height!=Math.round(h*dpr)){cv.width=Math.round(w*dpr);cv.height=Math.round(h*dpr);}
 gl.viewport(0,0,cv.width,cv.height);gl.clearColor(1,1,1,1);gl.clear(gl.COLOR_BUFFER_BIT|gl.DEPTH_BUFFER_BIT);
 const cy=Math.cos(st.yaw),sy=Math.sin(st.yaw),cp=Math.cos(st.pitch),sp=Math.sin(st.pitch);
 const ry=new Float32Array([cy,0,-sy,0, 0,1,0,0, sy,0,cy,0, 0,0,0,1]);
 const rx=new Float32Array([1,0,0,0, 0,cp,sp,0, 0,-sp,cp,0, 0,0,0,1]);
 const tr=new Float32Array([1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,-st.dist,1]);
 const f=1/Math.tan(0.35),a=cv.width/cv.height,n=0.05,fa=20;
 const pj=new Float32Array([f/a,0,0,0, 0,f,0,0, 0,0,(fa+n)/(n-fa),-1, 0,0,2*fa*n/(n-fa),0]);
 gl.uniformMatrix4fv(gl.getUniformLocation(pr,'m'),false,mul(pj,mul(tr,mul(rx,ry))));
 gl.drawElements(gl.TRIANGLES,idx.length,gl.UNSIGNED_INT,0);}
let drag=null;
cv.addEventListener('mousedown',e=>{drag=[e.clientX,e.clientY];e.preventDefault();});
window.addEventListener('mouseup',()=>{drag=null;});
window.addEventListener('mousemove',e=>{if(!drag)return;st.yaw+=(e.clientX-drag[0])*0.01;
 st.pitch=Math.max(-1.5,Math.min(1.5,st.pitch+(e.clientY-drag[1])*0.01));drag=[e.clientX,e.clientY];draw();});
cv.addEventListener('wheel',e=>{st.dist=Math.max(1.2,Math.min(12,st.dist*Math.exp(e.deltaY*0.001)));draw();e.preventDefault();},{passive:false});
cv.addEventListener('dblclick',()=>{st=Object.assign({},v0);draw();});
window.addEventListener('resize',draw);draw();
})();
"""


def _b64(arr: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(arr).tobytes()).decode("ascii")


def viewer_html(vertices_up: np.ndarray, faces: np.ndarray, uv: np.ndarray, texture_jpeg: bytes,
                element_id: str = "model-view", caption: str = "", height_px: int = 560,
                yaw_deg: float = 0.0, pitch_deg: float = 20.0) -> str:
    """HTML of an interactive view of a textured mesh, everything embedded.

    Parameters
    ----------
    vertices_up : (N, 3) positions in any unit, y up (x right, z towards the first viewer).
    faces : (M, 3) int, uv : (N, 2) texture coordinates, OBJ convention (v = 0 at the bottom).
    texture_jpeg : the texture image as JPEG bytes.
    element_id : the ``id`` of the outer ``<div>`` (unique on the page).
    yaw_deg, pitch_deg : the first view (turned about the vertical, then tilted down).
    """
    v = np.asarray(vertices_up, np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre = (lo + hi) / 2
    radius = max(float(np.linalg.norm(v - centre, axis=1).max()), 1e-9)
    pos = ((v - centre) / radius).astype("<f4")
    # WebGL's texture rows start at the image's top row (no UNPACK_FLIP_Y): t = 1 - v
    tuv = (np.asarray(uv, np.float64) * [1.0, -1.0] + [0.0, 1.0]).astype("<f4")
    data = {"pos": _b64(pos), "uv": _b64(tuv), "idx": _b64(np.asarray(faces, "<u4")),
            "tex": base64.b64encode(texture_jpeg).decode("ascii"),
            "yaw": float(np.radians(yaw_deg)), "pitch": float(np.radians(pitch_deg))}
    script = _SCRIPT % {"id": json.dumps(element_id), "data": json.dumps(data)}
    return (f'<div class="viewer" id="{html.escape(element_id)}">'
            f'<canvas style="width:100%;height:{int(height_px)}px;display:block;'
            f'border:1px solid #ccc;cursor:grab"></canvas>'
            f'<p class="viewer-msg">{html.escape(caption)}</p>'
            f"<script>{script}</script></div>")
